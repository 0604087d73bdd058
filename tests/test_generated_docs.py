"""The README's generated tables are what their commands make of the committed files — nothing typed in by hand.

Each block between ``<!-- NAME:begin -->`` and ``<!-- NAME:end -->`` is regenerated here from the files it cites
(``benchmarks/results/…``, committed) and compared with the README; a block that has drifted fails with the command
that rewrites it.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from benchmarks import recipe_ab

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"

BLOCKS = {  # marker → (the table its command makes, the command that rewrites it)
    "long-run": (
        lambda: recipe_ab.long_table(Path("benchmarks/results/wm-long")),
        "python -m benchmarks.recipe_ab --long benchmarks/results/wm-long --write README.md",
    ),
    "long-run-objects": (
        lambda: recipe_ab.long_table(Path("benchmarks/results/wm-objects"), "long-run-objects"),
        "python -m benchmarks.recipe_ab --long benchmarks/results/wm-objects --marker long-run-objects "
        "--write README.md",
    ),
    "long-run-reproject": (
        lambda: recipe_ab.long_table(Path("benchmarks/results/wm-long-reproject"), "long-run-reproject"),
        "python -m benchmarks.recipe_ab --long benchmarks/results/wm-long-reproject --marker long-run-reproject "
        "--write README.md",
    ),
    "continue-ab": (
        lambda: recipe_ab.continued_table(Path("benchmarks/results/wm-continue")),
        "python -m benchmarks.recipe_ab --continued benchmarks/results/wm-continue --write README.md",
    ),
    "reproject-ab": (
        lambda: recipe_ab.continued_table(Path("benchmarks/results/wm-reproject"), "reproject"),
        "python -m benchmarks.recipe_ab --continued benchmarks/results/wm-reproject --arms reproject --write README.md",
    ),
    "anchor-ab": (
        lambda: recipe_ab.continued_table(Path("benchmarks/results/wm-anchor"), "anchor"),
        "python -m benchmarks.recipe_ab --continued benchmarks/results/wm-anchor --arms anchor --write README.md",
    ),
    "shipped-models": (
        lambda: recipe_ab.shipped_table(),
        "python -m benchmarks.recipe_ab --shipped --write README.md",
    ),
    "cooldown-ab": (
        lambda: recipe_ab.continued_table(Path("benchmarks/results/wm-cool"), "cooldown"),
        "python -m benchmarks.recipe_ab --continued benchmarks/results/wm-cool --arms cooldown --write README.md",
    ),
    "decoder-ab": (
        lambda: recipe_ab.decoder_table(Path("benchmarks/results/wm-blend")),
        "python -m benchmarks.recipe_ab --decoders benchmarks/results/wm-blend --write README.md",
    ),
    "robot-maps-ab": (
        lambda: recipe_ab.continued_table(Path("benchmarks/results/wm-robot-maps"), "robot-maps"),
        "python -m benchmarks.recipe_ab --continued benchmarks/results/wm-robot-maps --arms robot-maps "
        "--write README.md",
    ),
}


def _block(doc: str, name: str) -> str | None:
    m = re.search(rf"<!-- {name}:begin -->\n(.*)\n<!-- {name}:end -->", doc, flags=re.S)
    return None if m is None else m[1]


@pytest.mark.parametrize("name", sorted(BLOCKS))
def test_readme_table_is_regenerated_from_its_files(name, monkeypatch):
    monkeypatch.chdir(ROOT)  # the tables name their folders relative to the checkout, as the README shows them
    make, command = BLOCKS[name]
    shown = _block(README.read_text(), name)
    if shown is None and name == "continue-ab" and not list(Path("benchmarks/results/wm-continue").glob("*.json")):
        pytest.skip("no continuation A/B committed yet (scripts/continue-ab.sh writes it)")
    assert shown is not None, f"README.md has no <!-- {name}:begin --> … <!-- {name}:end --> block"
    assert shown == make(), f"README.md's {name} table has drifted from its files: rerun `{command}`"


def test_a_changed_number_is_caught(tmp_path, monkeypatch):
    """The comparison above is not vacuous: one digit changed in a committed report changes the table."""
    import json
    import shutil

    monkeypatch.chdir(ROOT)
    src = Path("benchmarks/results/wm-long")
    before = recipe_ab.long_table(src)
    copy = tmp_path / "wm-long"
    shutil.copytree(src, copy)
    rep = sorted(copy.glob("fidelity-*.json"))[0]
    d = json.loads(rep.read_text())
    d["summary"]["psnr_model_rollout"] += 1.0
    rep.write_text(json.dumps(d))
    after = recipe_ab.long_table(copy).replace(str(copy), str(src))
    assert after != before


def test_an_arm_that_goes_on_with_the_starts_own_run_counts_from_its_step(tmp_path):
    """In a continuation table an ``--init`` arm's steps and minutes are its own; an arm that is the start's own run
    gone on (the same ``--out``) counts only what it added since the start's export."""
    import json

    def report(step, minutes, out):
        s = json.loads(Path(ROOT / "benchmarks/results/wm-cool/start.json").read_text())
        s["summary"]["model_training"] = {"step": step, "minutes": minutes, "command": f"echoarena train --out {out}"}
        return json.dumps(s)

    (tmp_path / "start.json").write_text(report(729, 145.5, "runs/long"))
    (tmp_path / "constant.json").write_text(report(1209, 173.0, "runs/long"))
    (tmp_path / "cool.json").write_text(report(480, 27.4, "runs/cool"))
    lines = recipe_ab.continued_table(tmp_path, "cooldown").split("\n")
    arms = [ln for ln in lines if ln.startswith("| the long") or ln.startswith("| a cool-down")]
    cells = {ln.split(" | ")[0]: ln.split(" | ")[1:3] for ln in arms}
    assert sorted(cells.values()) == [["480", "27"], ["480", "28"], ["–", "–"]]


def test_evaluation_tables_frame_dependence_from_its_file(tmp_path):
    """EVALUATION.md's frame-dependence section is the benchmark's rows for the ranked policies (a policy the file
    lacks is marked, not invented), and says how to measure it where the file is missing."""
    import json

    from echoarena.evaluation_document import _frame_dependence

    f = tmp_path / "fd.json"
    row = {"policy": "servo-expert", "success": 0.9, "success_first_look": 0.85, "gap_cm": 0.64, "steps_apart": 0.3}
    f.write_text(json.dumps({"command": "python -m benchmarks.frame_dependence", "episodes": 4, "rows": [row]}))
    text = "\n".join(_frame_dependence(["servo-expert", "act-6000"], f))
    assert "| servo-expert | 0.90 | 0.85 | 0.6 | 30% |" in text
    assert "| act-6000 | — | — | — | not measured |" in text
    assert "Not measured yet" in "\n".join(_frame_dependence(["servo-expert"], tmp_path / "missing.json"))


def test_evaluation_says_whose_shortfall_from_the_codec_alone_rows(tmp_path):
    """The codec-alone section tables the benchmark's rows, and "what bounds it" says whose the learned checkpoints'
    shortfall is from those numbers: the dynamics' where the codec's pictures keep the twin's order and outcomes,
    the codec's where they do not."""
    import json

    from echoarena.evaluation_document import _codec_alone, _codec_bound_line

    def write(codec_rates, lost):
        summary = [
            {
                "policy": f"p{i}",
                "episodes": 48,
                "twin": t,
                "codec": c,
                "arena": 0.3,
                "arena_decided": 40,
                "lost": lost,
                "gained": 0,
            }
            for i, (t, c) in enumerate(zip([0.1, 0.3, 0.6], codec_rates, strict=True))
        ]
        f = tmp_path / "ct.json"
        f.write_text(json.dumps({"command": "python -m benchmarks.codec_twin", "arena": "joint", "summary": summary}))
        return _codec_alone(f)

    lines, totals = write([0.12, 0.28, 0.62], 2)
    assert "| p2 | 0.60 | 0.62 | 0.30 (40) | 2 | 0 | 48 |" in "\n".join(lines)
    assert totals["episodes"] == 144 and totals["lost"] == 6 and totals["pearson_codec"] > 0.99
    assert "not its codec's" in "\n".join(_codec_bound_line(totals))
    _, totals = write([0.3, 0.1, 0.2], 20)
    assert "a sharper codec is part of the fix" in "\n".join(_codec_bound_line(totals))
    lines, totals = _codec_alone(tmp_path / "missing.json")
    assert totals is None and "Not measured yet" in lines[-1] and _codec_bound_line(totals) == []


def test_first_look_shows_a_policy_only_its_first_frames():
    """The benchmark's FirstLook: every call gets the episode's first frames (state and step still current)."""
    import numpy as np

    from benchmarks.frame_dependence import FirstLook
    from policies.base import PolicyObservation, PolicySpec

    class Recorder:  # the instrument: a policy that keeps what it was shown
        spec = PolicySpec(family="scripted", horizon=2)

        def __init__(self):
            self.seen = []

        def reset(self, instruction):
            self.seen.clear()

        def infer(self, obs):
            self.seen.append((obs.frames["side"][-1, 0, 0, 0], obs.step))
            return np.zeros((2, 8))

    rec = Recorder()
    pol = FirstLook(rec)
    for ep in range(2):
        pol.reset("x")
        for step in range(3):
            frame = np.full((1, 4, 4, 3), 10 * ep + step, np.uint8)
            pol.infer(PolicyObservation({"side": frame}, np.zeros(8), "x", step))
        assert rec.seen == [(10 * ep, 0), (10 * ep, 1), (10 * ep, 2)]


@pytest.mark.parametrize(
    "module, argv",
    [
        ("benchmarks.codec_twin", ["--rows", "r.jsonl"]),
        ("benchmarks.codec_twin", ["--rows", "r.jsonl", "--plain", "--tasks", "pick_place_red", "--workers", "1"]),
        ("benchmarks.frame_dependence", []),
        ("benchmarks.frame_dependence", ["--policies", "servo-expert", "act-6000", "--json", "x.json"]),
        ("benchmarks.replay_split", ["--run", "runs/headline", "--episodes", "4", "--write", "B.md"]),
        ("benchmarks.judge_on_twin", ["--run", "runs/x", "--judges", "a", "b", "--json", "j.json"]),
    ],
)
def test_a_benchmarks_recorded_command_parses_back_to_what_it_ran(module, argv):
    """The command a benchmark records is derived from its parsed arguments: run again, it parses to the same ones
    (defaults left out, the rest in the parser's order)."""
    import importlib
    import shlex

    ap = importlib.import_module(module).build_parser()
    from benchmarks.common import command_of

    args = ap.parse_args(argv)
    command = command_of(module, ap, args, always=("--episodes",) if module.endswith("dependence") else ())
    words = shlex.split(command)
    assert words[:3] == ["python", "-m", module]
    assert ap.parse_args(words[3:]) == args
    assert ("--tasks" in words) == ("--tasks" in argv)  # a default is not written out


def test_evaluation_says_whose_shortfall_from_the_replay_split(tmp_path):
    """The replay section tables the benchmark's rows, and "what bounds it" says from those numbers whether the
    learned checkpoints' order is lost closed loop (the replay keeps it) or already by the arena's rendering."""
    import json

    from echoarena.evaluation_document import _replay_bound_line, _replay_split

    def write(replay_pearson, loop_pearson):
        cell = {"pearson": None, "mmrv": None, "policies": 3}
        agreement = {
            f"{g}:{c}": dict(cell) for g in ("all", "learned") for c in ("judge_on_twin", "replay", "closed_loop")
        }
        agreement["learned:replay"]["pearson"], agreement["learned:closed_loop"]["pearson"] = (
            replay_pearson,
            loop_pearson,
        )
        summary = [
            {
                "policy": p,
                "episodes": 48,
                "twin": 0.5,
                "twin_decided": 48,
                "judge_on_twin": 0.5,
                "replay": r,
                "replay_decided": 40,
                "closed_loop": c,
                "closed_loop_decided": 44,
                "replay_agrees": 0.8,
                "twin_kept": 1.0,
                "replay_kept": 0.8,
                "closed_loop_kept": 0.7,
            }
            for p, r, c in (("act-6000", 0.5, 0.2), ("servo-expert", 0.6, 0.6))
        ]
        rows = [{"twin": False, "replay": v} for v in (True, False, False, None)]
        f = tmp_path / "rs.json"
        f.write_text(
            json.dumps(
                {
                    "command": "python -m benchmarks.replay_split",
                    "arena": "joint",
                    "summary": summary,
                    "agreement": agreement,
                    "rows": rows,
                }
            )
        )
        return _replay_split(f)

    lines, totals = write(0.95, 0.04)
    assert "| act-6000 | 0.50 | 0.50 | 0.50 (40) | 0.20 (44) | 0.80 | 1.00 / 0.80 / 0.70 |" in "\n".join(lines)
    line = "\n".join(_replay_bound_line(totals))
    assert (
        "closed loop, that lose it" in line and "by 0.30 on average" in line and "the other policies' by 0.00" in line
    )
    assert "calls 0.33 of the twin's decided failures successes" in line
    _, totals = write(0.3, 0.04)
    assert "the world model does not render what the actions did" in "\n".join(_replay_bound_line(totals))
    _, totals = write(0.95, 0.92)  # both keep the learned order: neither of the above is said
    line = "\n".join(_replay_bound_line(totals))
    assert "keeps their order both ways" in line and "that lose it" not in line and "does not render" not in line
    lines, totals = _replay_split(tmp_path / "missing.json")
    assert totals is None and "Not measured yet" in lines[-1] and _replay_bound_line(totals) == []


def test_evaluation_tables_the_lockstep_runs_and_says_whose_loss_it_is(tmp_path):
    """The lockstep sections: each condition's real success beside the headline's twin rate on the same scenes,
    which generated view costs the learned checkpoints most, and — with the judge's verdicts on the all-generated
    episodes — whether the closed loop or the reading of its frames loses the order."""
    import json

    from echoarena.evaluation_document import (
        _closed_loop_truth,
        _closed_loop_truth_line,
        _view_bound_line,
        _view_swap,
    )

    twin_rates = {"act-6000": 0.25, "act-cool-1000": 0.5, "act-cool-4000": 0.75}
    headline = [
        {"env": "twin", "policy": p, "task": "t", "seed": s, "success": s < 4 * r}
        for p, r in twin_rates.items()
        for s in range(4)
    ]
    rows = []
    for p, r in twin_rates.items():
        for s in range(4):
            ok = s < 4 * r
            rows += [
                {"policy": p, "task": "t", "seed": s, "condition": "side", "success": ok},
                {"policy": p, "task": "t", "seed": s, "condition": "wrist", "success": ok and s == 0},
                # what it did in the arena keeps the order; the judge says success everywhere
                {"policy": p, "task": "t", "seed": s, "condition": "both", "success": ok and s < 2, "judged": True},
            ]
    f = tmp_path / "vs.json"
    f.write_text(json.dumps({"command": "python -m benchmarks.view_swap", "rows": rows}))
    lines, totals = _view_swap(headline, f)
    assert "| act-cool-4000 | 0.75 | 0.50 | 0.75 | 0.25 |" in "\n".join(lines)
    line = "\n".join(_view_bound_line(totals))
    assert "side generated only: 0.00" in line and "the generated wrist view is the one that misleads them most" in line
    lines, totals = _closed_loop_truth(headline, f)
    assert "| act-6000 | 0.25 | 0.25 | 1.00 (4) | 3 | 0 |" in "\n".join(lines)
    line = "\n".join(_closed_loop_truth_line(totals))
    assert "the arena's closed loop itself keeps their order" in line and "calling 7 of the 12 decided" in line
    for r in rows:
        r["judged"] = r["success"]  # a judge that reads every episode right: nothing to blame on the reading
    f.write_text(json.dumps({"command": "python -m benchmarks.view_swap", "rows": rows}))
    assert "the judge's reading of its frames keeps it too" in "\n".join(
        _closed_loop_truth_line(_closed_loop_truth(headline, f)[1])
    )
    assert _closed_loop_truth(headline, tmp_path / "none.json")[1] is None
    # benchmarks.view_swap --twin-run: the same table and sentence from its record in memory, for any model
    from echoarena.evaluation_document import closed_loop_truth_report

    record = json.loads(f.read_text())
    f.unlink()  # (read from the record, not the file)
    report = closed_loop_truth_report(headline, record, f)
    f.write_text(json.dumps(record))
    assert report == _closed_loop_truth(headline, f)[0] + _closed_loop_truth_line(_closed_loop_truth(headline, f)[1])

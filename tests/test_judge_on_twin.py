"""``benchmarks.judge_on_twin``: judges reading the twin's own logged frames, scored against MuJoCo.

The benchmark's premise is that the frames it hands a judge from an episode's MCAP file are the frames the arena's
judge read when the episode ran, so a judge chosen on it is chosen for what it will see. Checked on the real twin with
a real MCAP log and the shipped judge; the summary's counts and rankings on rows whose answers are known.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from benchmarks.judge_on_twin import run_unit, summarise
from echoarena.arena import EpisodeSpec, TwinEnvironment, run_episodes
from echoarena.episode_recorder import EpisodeRecorder
from echoarena.judge import FrameJudge, default_judge_path
from policies import registry


@pytest.mark.slow
def test_the_judge_reads_from_the_mcap_log_what_it_read_when_the_episode_ran(tmp_path):
    judge_path = str(default_judge_path())
    judge = FrameJudge.from_pretrained(judge_path)
    specs = [EpisodeSpec("pick_place_red", 21 + k, p) for k, p in enumerate(["servo-expert", "servo-lost"])]
    env = TwinEnvironment()
    rec = EpisodeRecorder(tmp_path / "mcap", env.embodiment, image_format="png")  # lossless: the very frames
    recs = run_episodes(
        env,
        specs,
        lambda s: registry.make(s.policy, s.seed),
        frame_every=3,
        keep_steps=judge.steps_read,
        observers=[rec],
    )
    paths = rec.finish(recs)
    direct = judge.judge([(r.frames, r.spec.task, r.commands) for r in recs])
    items = [
        {
            "policy": s.policy,
            "task": s.task,
            "seed": s.seed,
            "mcap": str(p.relative_to(tmp_path)),
            "success": bool(r.outcome["success"]),
        }
        for s, r, p in zip(specs, recs, paths, strict=True)
    ]
    rows = run_unit(items, {"run": str(tmp_path), "judges": [judge_path], "threads": 1})
    for row, v in zip(rows, direct, strict=True):
        assert row[f"{judge_path}:p"] == pytest.approx(v["p_success"], abs=1e-4)
        assert row[judge_path] == (None if v["unsure"] else bool(v["success"]))
        assert "mcap" not in row


def test_the_summary_counts_each_judges_errors_and_ranks_the_pool():
    def row(policy, success, a, b, task="push_blue_target"):
        return {
            "policy": policy,
            "task": task,
            "seed": 0,
            "success": success,
            "A": a,
            "A:p": float(a or 0),
            "B": b,
            "B:p": float(b or 0),
        }

    rows = [
        row("servo-expert", True, True, True),
        row("servo-expert", True, False, True),
        row("servo-lost", False, True, False),
        row("servo-lost", False, None, False),
        row("act-1", True, True, True),
        row("act-1", False, True, False),
        row("act-2", False, False, False),
        row("act-2", False, True, None),
        row("dpt-3", True, True, True),
        row("dpt-3", True, True, True),
    ]
    s = summarise(rows, ["A", "B"], {"act-1", "act-2", "dpt-3"})
    a, b = s["A"], s["B"]
    assert a["errors"]["scripted push_blue_target"] == {"false_successes": 1, "missed_successes": 1, "undecided": 1}
    assert a["errors"]["learned push_blue_target"] == {"false_successes": 2, "missed_successes": 0, "undecided": 0}
    assert b["undecided"] == 1 and sum(e["false_successes"] + e["missed_successes"] for e in b["errors"].values()) == 0
    assert b["agreement"]["all"]["pearson"] == pytest.approx(1.0) and b["agreement"]["all"]["mmrv"] == 0
    assert a["agreement"]["learned"]["policies"] == 3 and a["agreement"]["all"]["policies"] == 5
    assert a["accuracy_decided"] == pytest.approx(5 / 9)
    # forced: every episode by p >= 0.5 — B's undecided act-2 episode (p 0) counts as the failure it was
    fb = b["agreement"]["all:forced"]
    assert fb["policies"] == 5 and fb["pearson"] == pytest.approx(1.0) and fb["mmrv"] == 0
    assert a["agreement"]["learned:forced"]["policies"] == 3
    lost = next(p for p in a["policies"] if p["policy"] == "servo-lost")
    assert lost == {
        "policy": "servo-lost",
        "episodes": 2,
        "twin": 0.0,
        "judge": 1.0,
        "decided": 1,
        "false_successes": 1,
        "missed_successes": 0,
    }
    json.dumps(s)  # the record is plain JSON


def test_evaluation_reads_the_run_judges_bound_only_from_its_own_judge_on_its_own_scenes(tmp_path):
    """EVALUATION.md's "what bounds it" quotes the run's judge reading the twin's frames of the run's scenes; it
    names a better candidate, tolerates a couple of episodes that ended otherwise when recorded again, and reads
    nothing when the run's judge is not in the record or the record's scenes are another run's."""
    from echoarena.evaluation_document import _judge_on_twin, _judge_on_twin_line

    outcomes = {"servo-expert": [1, 1, 1, 1], "servo-slow": [1, 1, 0, 0], "servo-lost": [0, 0, 0, 1]}
    reads = {  # A: the run's judge (misses servo-slow's successes); B reads every episode right
        "A": {"servo-expert": [1, 1, 1, 0], "servo-slow": [0, 0, 0, 0], "servo-lost": [0, 1, 1, None]},
        "B": {p: list(o) for p, o in outcomes.items()},
    }
    rows = []
    for p, os_ in outcomes.items():
        for k, ok in enumerate(os_):
            r = {"policy": p, "task": "push_blue_target", "seed": k, "success": bool(ok)}
            for j in reads:
                v = reads[j][p][k]
                r[j], r[f"{j}:p"] = (None if v is None else bool(v)), 0.5 if v is None else float(v)
            rows.append(r)
    record = {
        "command": "python -m benchmarks.judge_on_twin --run r --judges A B",
        "judges": {"A": "models/judge sha256:aaaa", "B": "runs/cand sha256:bbbb"},
        "summary": summarise(rows, ["A", "B"], set()),
        "rows": rows,
    }
    f = tmp_path / "jot.json"
    f.write_text(json.dumps(record))
    run_rows = [dict(r, env="twin") for r in rows] + [dict(rows[0], env="joint")]
    res = {"model_ids": {"judge": "echoarena/models/twin-judge sha256:aaaa"}}
    lines, totals = _judge_on_twin(run_rows, res, f)
    text = "\n".join(lines)
    assert "| **`A`** (this run's) | 1 of 12 | 2 | 3 | 0.55 |" in text
    assert "| `B` | 0 of 12 | 0 | 0 | 1.00 | 1.00 / 0.000 (3) |" in text
    line = "\n".join(_judge_on_twin_line(totals))
    assert "ranks all 3 policies at Pearson" in line and "leaving 1 of 12 undecided" in line
    assert "misses MMRV ≤ 0.05 on the whole pool" in line and "`B` reads them best (Pearson 1.00 / MMRV 0.000" in line

    # another judge judged the run: the table stays, the bound is not read from it
    lines, totals = _judge_on_twin(run_rows, {"model_ids": {"judge": "x sha256:cccc"}}, f)
    assert totals is None and "is not among them" in "\n".join(lines)
    # one of 12 episodes ended otherwise when recorded again (over 2%): another run's scenes
    changed = [dict(r, success=not r["success"]) if i == 0 else r for i, r in enumerate(run_rows)]
    lines, totals = _judge_on_twin(changed, res, f)
    assert totals is None and "**Not this run's scenes.** 0 of the record's episodes" in "\n".join(lines)
    # a scene the run never ran
    lines, totals = _judge_on_twin(run_rows[1:], res, f)
    assert totals is None and "1 of the record's episodes are not among" in "\n".join(lines)
    # not measured: the command to measure it
    lines, totals = _judge_on_twin(run_rows, res, tmp_path / "none.json")
    assert totals is None and "Not measured yet" in lines[-1]


def test_an_arenas_logged_episodes_are_judged_against_the_twins_outcome_on_the_same_scene(tmp_path):
    """``--env joint``: the arena's episodes (their logs) are the work, the twin's outcome on each scene the truth,
    and the run's live verdict rides along as the judge ``live``; episodes without a log or a twin scene are refused
    by name, as is an arena the run does not have."""
    from benchmarks.judge_on_twin import arena_items

    (tmp_path / "mcap").mkdir()
    rows = []
    for seed, (truth, verdict, unsure) in enumerate([(True, False, False), (False, True, True)]):
        rows.append({"policy": "act-1", "task": "t", "seed": seed, "env": "twin", "success": truth})
        log = f"mcap/act-1__t__{seed}__wm-joint.mcap"
        (tmp_path / log).write_bytes(b"")
        judged = {"p_success": 0.3 if not verdict else 0.6}
        rows.append(
            {"policy": "act-1", "task": "t", "seed": seed, "env": "joint", "success": verdict, "unsure": unsure}
            | {"judge": judged, "mcap": log}
        )
    items, live = arena_items(rows, tmp_path, "joint", ["act-1"])
    assert [(i["seed"], i["success"], i["mcap"].endswith("wm-joint.mcap")) for i in items] == [
        (0, True, True),
        (1, False, True),
    ]
    assert live[("act-1", "t", 0)] == {"live": False, "live:p": 0.3}
    assert live[("act-1", "t", 1)] == {"live": None, "live:p": 0.6}  # unsure: undecided
    with pytest.raises(SystemExit, match="--env ee_pose: the run has no episodes in that arena .its arenas: joint"):
        arena_items(rows, tmp_path, "ee_pose", ["act-1"])
    (tmp_path / rows[3]["mcap"]).unlink()
    with pytest.raises(SystemExit, match="1 of 2 episodes have no MCAP log here and 0 have no twin"):
        arena_items(rows, tmp_path, "joint", ["act-1"])
    (tmp_path / rows[3]["mcap"]).write_bytes(b"")
    with pytest.raises(SystemExit, match="0 of 2 episodes have no MCAP log here and 1 have no twin"):
        arena_items(rows[1:], tmp_path, "joint", ["act-1"])


def test_evaluation_sets_the_best_twin_reader_against_the_arenas_own_frames(tmp_path):
    """EVALUATION.md reads the arena record only for this run's arena episodes (its live verdicts are the run's), and
    says where the judge that reads the twin's frames best lands on the arena's frames, against the live verdicts."""
    from echoarena.evaluation_document import _judges_on_arena, _judges_on_arena_line

    truth = {"servo-expert": [1, 1, 1, 1], "servo-slow": [1, 1, 0, 0], "servo-lost": [0, 0, 0, 1]}
    reads = {  # on the arena's frames: A (the best twin reader) calls failures successes; B reads them right
        "A": {"servo-expert": [1, 1, 0, 0], "servo-slow": [1, 1, 1, 1], "servo-lost": [1, 1, 0, 1]},
        "B": {p: list(o) for p, o in truth.items()},
        "live": {"servo-expert": [1, 1, 1, 0], "servo-slow": [1, 0, 0, 0], "servo-lost": [0, 1, 0, 1]},
    }
    rec_rows, run_rows = [], []
    for p, os_ in truth.items():
        for k, ok in enumerate(os_):
            r = {"policy": p, "task": "push_blue_target", "seed": k, "success": bool(ok)}
            for j in reads:
                r[j], r[f"{j}:p"] = bool(reads[j][p][k]), float(reads[j][p][k])
            rec_rows.append(r)
            run_rows.append({"policy": p, "task": "push_blue_target", "seed": k, "env": "twin", "success": bool(ok)})
            run_rows.append(
                {"policy": p, "task": "push_blue_target", "seed": k, "env": "joint", "unsure": False}
                | {"success": bool(reads["live"][p][k])}
            )
    record = {
        "command": "python -m benchmarks.judge_on_twin --run r --env joint --judges A B",
        "env": "joint",
        "summary": summarise(rec_rows, ["A", "B", "live"], set()),
        "rows": rec_rows,
    }
    f = tmp_path / "joa.json"
    f.write_text(json.dumps(record))
    lines, arena = _judges_on_arena(run_rows, {}, f)
    assert arena is not None and "| `A` | 0 of 12 | 4 | 2 | 0.50 | 0.50 |" in "\n".join(lines)
    twin = {"file": "jot.json", "judge": "A", "summary": summarise(rec_rows, ["B", "A"], set()) | {}}
    twin["summary"]["A"]["agreement"]["all"]["mmrv"] = 0.0  # A reads the twin's frames best
    twin["summary"]["B"]["agreement"]["all"]["mmrv"] = 0.1
    line = "\n".join(_judges_on_arena_line(arena, twin))
    assert "The judge that reads the twin's own frames best, `A`" in line and "worse than the run's live" in line
    assert "the best reading of the arena's frames, `B`, reaches Pearson 1.00 / MMRV 0.000" in line
    assert "4 successes of `A` that the twin's same scene did not have" in line
    # another run's arena episodes: their live verdicts differ from this run's
    other = [dict(r, success=not r["success"]) if r["env"] == "joint" else r for r in run_rows]
    lines, arena = _judges_on_arena(other, {}, f)
    assert arena is None and "**Not this run's episodes.**" in "\n".join(lines)
    assert _judges_on_arena_line(None, twin) == []


def test_rows_from_an_earlier_record_score_an_ensemble_from_its_members_stored_p(tmp_path):
    """``--rows-from``: no log is read again; an ensemble's verdicts come from its members' stored p (weighted mean,
    its own threshold); a record of another run, env or episode set, or of members retrained since, is refused."""
    import torch

    from benchmarks.judge_on_twin import carried_rows
    from echoarena.judge import JudgeNet
    from echoarena.judge.ensemble import JudgeEnsemble
    from echoarena.provenance import shown_path, weights_id

    folders = []
    for name, p in (("a", 0.9), ("b", 0.2)):
        net = JudgeNet(tasks=("push_blue_target",), width=4, hidden=8, image_size=(16, 16), threshold=0.6)
        with torch.no_grad():
            net.head[-1].bias.fill_(float(torch.logit(torch.tensor(p))))
        net.save_pretrained(tmp_path / name)
        folders.append(tmp_path / name)
    members = [FrameJudge.from_pretrained(f) for f in folders]
    JudgeEnsemble(members, [0.75, 0.25], 0.65).save_pretrained(tmp_path / "ens")
    a, b = (shown_path(str(f.resolve())) for f in folders)
    rows = [
        {"policy": "servo-expert", "task": "push_blue_target", "seed": s, "success": True, a: None, f"{a}:p": pa}
        | {b: None, f"{b}:p": pb}
        for s, pa, pb in ((0, 0.9, 0.9), (1, 0.9, 0.1), (2, 0.1, 0.3))
    ]
    record = {"run": "runs/x", "env": "joint", "judges": {a: weights_id(folders[0]), b: weights_id(folders[1])}}
    src = tmp_path / "record.json"
    src.write_text(json.dumps(record | {"rows": rows}))
    items = [{k: r[k] for k in ("policy", "task", "seed")} for r in rows]
    ens = str(tmp_path / "ens")
    out = carried_rows(src, Path("runs/x"), "joint", [ens], items)
    # 0.9, 0.75*0.9 + 0.25*0.1 = 0.7 and 0.75*0.1 + 0.25*0.3 = 0.15: all confident at 0.65
    assert [r[f"{ens}:p"] for r in out] == pytest.approx([0.9, 0.7, 0.15])
    assert [r[ens] for r in out] == [True, True, False]
    with pytest.raises(SystemExit, match="env ee_pose"):
        carried_rows(src, Path("runs/x"), "ee_pose", [ens], items)
    with pytest.raises(SystemExit, match="episodes are not the run's"):
        carried_rows(src, Path("runs/x"), "joint", [ens], items[:2])
    src.write_text(json.dumps(record | {"rows": rows, "judges": {a: "a sha256:0000", b: record["judges"][b]}}))
    with pytest.raises(SystemExit, match="retrained since"):
        carried_rows(src, Path("runs/x"), "joint", [ens], items)

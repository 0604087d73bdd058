"""``benchmarks.judge_on_twin``: judges reading the twin's own logged frames, scored against MuJoCo.

The benchmark's premise is that the frames it hands a judge from an episode's MCAP file are the frames the arena's
judge read when the episode ran, so a judge chosen on it is chosen for what it will see. Checked on the real twin with
a real MCAP log and the shipped judge; the summary's counts and rankings on rows whose answers are known.
"""

from __future__ import annotations

import json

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

"""Judge ensembles (``echoarena judge-ensemble``): members' stage probabilities mixed with weights chosen by the Brier
score on labelled episodes, saved as a folder that moves with its members, opened wherever a judge folder is.

Fast tests use real ``JudgeNet`` folders whose heads are set to known probabilities, so every mixture has a known
answer; the slow one runs the command on closed-loop episodes of the shipped world model with the shipped judges,
and a leaderboard judged by the result.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from echoarena.judge import FrameJudge, JudgeNet, default_judge_path
from echoarena.judge.ensemble import (
    JudgeEnsemble,
    calibrate_ensemble,
    judge_digest,
    load_judge,
    simplex_weights,
)

TASK = "push_blue_target"
SIZE = (16, 16)
ROOT = Path(__file__).resolve().parents[1]


def _constant_judge(folder: Path, p: list[float], tasks=(TASK,)) -> FrameJudge:
    """A real judge folder whose verdict is ``p`` (one per stage) whatever it reads: the head's last layer is its
    bias alone."""
    net = JudgeNet(tasks=tasks, width=4, hidden=8, image_size=SIZE, threshold=0.6)
    with torch.no_grad():
        net.head[-1].weight.zero_()
        net.head[-1].bias.copy_(torch.logit(torch.tensor(p)))
    net.save_pretrained(folder)
    return FrameJudge.from_pretrained(folder)


def _episodes(n: int) -> list[tuple]:
    rng = np.random.default_rng(0)
    frames = [rng.integers(0, 255, (*SIZE, 3), dtype=np.uint8) for _ in range(13)]
    return [({"side": frames, "wrist": frames}, TASK) for _ in range(n)]


@pytest.fixture
def members(tmp_path):
    hi = _constant_judge(tmp_path / "judges" / "hi", [0.9, 0.9, 0.9, 0.9])
    lo = _constant_judge(tmp_path / "judges" / "lo", [0.2, 0.1, 0.1, 0.1])
    return hi, lo


def test_the_weights_with_the_lowest_brier_score_are_chosen(members):
    hi, lo = members
    truth = [True] * 15 + [False] * 5  # 75% succeed: the best mixed p is 0.75, i.e. 0.9 w + 0.1 (1 − w), w = 0.8125
    ens, report = calibrate_ensemble([hi, lo], _episodes(20), truth, grid_step=0.05)
    assert report["chosen"]["weights"] == pytest.approx([0.8, 0.2])  # p 0.74 beats 0.78 (w 0.85)
    assert report["chosen"]["brier"] == pytest.approx(0.75 * 0.26**2 + 0.25 * 0.74**2)
    assert report["members"][hi.path]["brier"] == pytest.approx(0.75 * 0.1**2 + 0.25 * 0.9**2)
    assert len(report["grid"]) == 21 and report["chosen"]["brier"] <= min(g["brier"] for g in report["grid"])
    # every episode is called a success and 75% are: no threshold reaches 95% of confident verdicts right
    assert report["threshold"] == 0.99 and report["coverage"] == 0
    v = ens.judge(_episodes(1))[0]
    assert v["p_success"] == pytest.approx(0.74, abs=1e-4) and v["unsure"] and v["success"] is None
    assert v["stages"]["reach_source"] == pytest.approx(0.8 * 0.9 + 0.2 * 0.2, abs=1e-4)
    # all succeed: the confident member alone, and a threshold its verdicts reach
    ens, report = calibrate_ensemble([hi, lo], _episodes(10), [True] * 10, grid_step=0.25)
    assert report["chosen"]["weights"] == [1.0, 0.0] and report["threshold"] == 0.5 and report["coverage"] == 1
    assert ens.judge(_episodes(1))[0]["success"] is True
    with pytest.raises(ValueError, match="matching, non-empty"):
        calibrate_ensemble([hi, lo], _episodes(2), [True])


def test_the_simplex_grid():
    assert simplex_weights(2, 0.5) == [(0.0, 1.0), (0.5, 0.5), (1.0, 0.0)]
    assert len(simplex_weights(3, 0.1)) == 66 and all(abs(sum(w) - 1) < 1e-9 for w in simplex_weights(3, 0.1))
    with pytest.raises(ValueError, match="--grid-step 0.3: must divide 1"):
        simplex_weights(2, 0.3)
    for bad in (0, -0.1, 2):
        with pytest.raises(ValueError, match=f"--grid-step {bad}: must be in"):
            simplex_weights(2, bad)


def test_an_ensemble_folder_round_trips_moves_with_its_members_and_names_their_weights(members, tmp_path):
    hi, lo = members
    ens = JudgeEnsemble([hi, lo], [3, 1], 0.7)
    assert ens.weights == [0.75, 0.25]
    folder = tmp_path / "judges" / "ens"
    ens.save_pretrained(folder, {"episodes": 1}, "echoarena judge-ensemble …")
    spec = json.loads((folder / "ensemble.json").read_text())
    assert spec["members"] == ["../hi", "../lo"] and spec["threshold"] == 0.7
    back = load_judge(folder)
    assert isinstance(back, JudgeEnsemble) and back.weights == [0.75, 0.25] and back.threshold == 0.7
    assert isinstance(load_judge(tmp_path / "judges" / "hi"), FrameJudge)
    p = back.judge(_episodes(1))[0]["p_success"]
    assert p == pytest.approx(0.75 * 0.9 + 0.25 * 0.1, abs=1e-4)
    assert back.steps_read(None, 60) == hi.steps_read(None, 60) and back.image_size == SIZE
    # the folder and its members copied elsewhere together: the relative paths still find them
    moved = shutil.copytree(tmp_path / "judges", tmp_path / "elsewhere" / "judges")
    assert load_judge(moved / "ens").judge(_episodes(1))[0]["p_success"] == pytest.approx(p)
    # its id covers the members' weights: a member retrained in place is another ensemble
    before = judge_digest(folder)
    assert before == judge_digest(folder) and judge_digest(moved / "hi") != before
    _constant_judge(tmp_path / "judges" / "lo", [0.3, 0.3, 0.3, 0.3])
    assert judge_digest(folder) != before
    from echoarena.leaderboard import LeaderboardConfig, _judge, _model_ids

    ids = _model_ids(LeaderboardConfig(policies=["servo-expert", "servo-lost"], tasks=[TASK], judge=str(folder)))
    assert ids["judge"].endswith(f"sha256:{judge_digest(folder)}")
    assert _judge(str(folder)).judge(_episodes(1))[0]["p_success"] == pytest.approx(0.75 * 0.9 + 0.25 * 0.3, abs=1e-4)


def test_bad_ensembles_are_refused_by_name(members, tmp_path):
    hi, lo = members
    with pytest.raises(ValueError, match="weights: 1 for 2 member judges"):
        JudgeEnsemble([hi, lo], [1], 0.8)
    with pytest.raises(ValueError, match="must be finite, ≥ 0 and not all 0"):
        JudgeEnsemble([hi, lo], [0, 0], 0.8)
    with pytest.raises(ValueError, match=r"threshold 1.2: must be in \[0.5, 1\)"):
        JudgeEnsemble([hi, lo], [1, 1], 1.2)
    other = _constant_judge(tmp_path / "other-tasks", [0.5] * 4, tasks=("pick_place_red",))
    with pytest.raises(ValueError, match="disagree on their tasks"):
        JudgeEnsemble([hi, other], [1, 1], 0.8)
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "ensemble.json").write_text("{not json")
    with pytest.raises(ValueError, match="ensemble.json is not an ensemble"):
        load_judge(bad)
    JudgeEnsemble([hi, lo], [1, 1], 0.8).save_pretrained(tmp_path / "judges" / "gone")
    shutil.rmtree(tmp_path / "judges" / "lo")
    with pytest.raises(FileNotFoundError, match="member ../lo"):
        load_judge(tmp_path / "judges" / "gone")


def test_the_benchmark_scores_an_ensemble_from_its_members_stored_probabilities(members, tmp_path):
    from benchmarks.judge_closed_loop import _data_of, rows_from
    from echoarena.provenance import shown_path

    hi, lo = members
    ens = JudgeEnsemble([hi, lo], [1, 3], 0.6, str(tmp_path / "ens"))
    a, b = shown_path(hi.path), shown_path(lo.path)
    record = {
        "command": "python -m benchmarks.judge_closed_loop --data d1 d2 --judges x",
        "rows": [
            {"policy": "p", "task": TASK, "seed": 0, "success": True, a: True, f"{a}:p": 0.9, b: None, f"{b}:p": 0.5},
            {"policy": "p", "task": TASK, "seed": 1, "success": False, a: None, f"{a}:p": 0.3, b: False, f"{b}:p": 0.1},
        ],
    }
    rows = rows_from(record, {a: hi, "ens": ens}, tmp_path / "r.json")
    assert rows[0][a] is True and rows[0]["ens:p"] == pytest.approx(0.25 * 0.9 + 0.75 * 0.5)  # 0.6: confident
    assert rows[0]["ens"] is True and rows[1]["ens:p"] == pytest.approx(0.15) and rows[1]["ens"] is False
    assert "ens" not in record["rows"][0]  # the record itself untouched
    with pytest.raises(ValueError, match="holds no verdicts of it; score it on the episodes themselves"):
        rows_from(record, {"new": hi}, tmp_path / "r.json")
    assert _data_of(record) == ["d1", "d2"] and _data_of({"data": ["x"]}) == ["x"]


def test_a_stored_ensemble_column_is_scored_again_from_its_members(members, tmp_path):
    """An ensemble calibrated again since a record was written: its stale columns are dropped and it is scored from
    its members' stored p with today's weights and threshold; a trained judge's columns are carried as stored."""
    from benchmarks.judge_closed_loop import forget_ensembles, rows_from
    from echoarena.provenance import shown_path

    hi, lo = members
    folder = tmp_path / "ens"
    JudgeEnsemble([hi, lo], [1, 1], 0.6).save_pretrained(folder)
    a, b, e = shown_path(hi.path), shown_path(lo.path), shown_path(str(folder))
    row = {"policy": "p", "task": TASK, "seed": 0, "success": True, a: True, f"{a}:p": 0.9, b: None, f"{b}:p": 0.5}
    record = {"rows": [row | {e: False, f"{e}:p": 0.1}]}  # written by an earlier calibration of the ensemble
    assert forget_ensembles(record, [hi.path, str(folder)]) == {e, f"{e}:p"}
    again = rows_from(record, {a: None, e: load_judge(folder)}, tmp_path / "r.json")
    assert again[0][f"{e}:p"] == pytest.approx(0.7) and again[0][e] is True and again[0][a] is True
    assert forget_ensembles({"rows": [row | {"x": True, "x:p": 0.9}]}, [hi.path, str(tmp_path / "x")]) == set()


def test_a_coverage_floor_caps_the_calibrated_threshold():
    """``--min-coverage``: the threshold that reaches the target accuracy, lowered to the highest one that still
    decides the given share of the calibration episodes."""
    from echoarena.judge import calibrate_threshold

    y = np.array([1, 1, 1, 0, 0, 0, 1, 0], float)
    p = np.array([0.95, 0.9, 0.8, 0.1, 0.05, 0.2, 0.375, 0.575])  # confidences 0.95 0.9 0.8 0.9 0.95 0.8 0.625 0.575
    assert calibrate_threshold(p, y, 0.95) == 0.63  # 6 of 8 decided, all right
    assert calibrate_threshold(p, y, 0.95, min_coverage=0.75) == 0.63  # 6 of 8 is 0.75: no cap
    assert calibrate_threshold(p, y, 0.95, min_coverage=0.8) == 0.62  # 7 of 8: the 0.625 episode must be decided
    assert calibrate_threshold(p, y, 0.95, min_coverage=1.0) == 0.57  # every one, the 0.575 too
    never = (np.array([0.9, 0.1]), np.array([0.0, 1.0]))
    assert calibrate_threshold(*never, 0.95) == 0.99 and calibrate_threshold(*never, 0.95, min_coverage=0.5) == 0.9
    with pytest.raises(ValueError, match="min_coverage 1.5"):
        calibrate_threshold(p, y, 0.95, min_coverage=1.5)


def test_calibrate_ensemble_reports_the_threshold_the_floor_capped(members):
    hi, lo = members
    truth = [True] * 6 + [False] * 4  # hi is right on 6 of 10 at confidence 0.9: never 95%
    _, plain = calibrate_ensemble([hi, lo], _episodes(10), truth, grid_step=0.5)
    _, floored = calibrate_ensemble([hi, lo], _episodes(10), truth, grid_step=0.5, min_coverage=0.9)
    assert plain["threshold"] == plain["threshold_for_accuracy"] and plain["min_coverage"] == 0.0
    assert floored["threshold_for_accuracy"] == plain["threshold"] and floored["coverage"] >= 0.9
    assert floored["threshold"] < plain["threshold"] and floored["min_coverage"] == 0.9


@pytest.mark.slow
def test_the_command_calibrates_the_shipped_judges_on_closed_loop_episodes(tmp_path):
    """``echoarena judge-ensemble`` on real closed-loop episodes; the benchmark then scores it on them directly and
    from its members' stored rows alike; a leaderboard named it as its judge reads the arena's episodes with it."""
    from benchmarks.judge_closed_loop import judge_rows, rows_from
    from echoarena.judge.closed_loop_episodes import write_closed_loop_episodes
    from echoarena.leaderboard import LeaderboardConfig, load_rows, run_leaderboard
    from echoarena.provenance import shown_path

    data = tmp_path / "cal"
    write_closed_loop_episodes(data, ["servo:bias=0.03,servo=off"], [TASK], 2, 940000, progress=False)
    shipped, nxt = default_judge_path(), ROOT / "echoarena" / "models" / "twin-judge-next"
    out = tmp_path / "ens"

    def cli(*args):
        return subprocess.run([sys.executable, "-m", "echoarena", *args], capture_output=True, text=True, cwd=ROOT)

    r = cli(
        "judge-ensemble",
        "--judges",
        str(shipped),
        str(nxt),
        "--calibration-data",
        str(data),
        "--out",
        str(out),
        "--grid-step",
        "0.25",
    )
    assert r.returncode == 0, r.stderr
    said = json.loads(r.stdout)
    assert said["episodes"] == 2 and len(json.loads((out / "ensemble.json").read_text())["calibration"]["grid"]) == 5
    card = (out / "README.md").read_text()
    assert "servo:bias=0.03,servo=off" in card and "| this ensemble |" in card
    ens = load_judge(out)
    digest_before_eval = judge_digest(out)
    a, b = shown_path(shipped), shown_path(nxt)
    direct = judge_rows(
        [data], {"ens": ens, a: FrameJudge.from_pretrained(shipped), b: FrameJudge.from_pretrained(nxt)}
    )
    w = ens.weights
    for row in direct:
        assert row["ens:p"] == pytest.approx(w[0] * row[f"{a}:p"] + w[1] * row[f"{b}:p"], abs=2e-4)
    stored = [{k: v for k, v in row.items() if not k.startswith("ens")} for row in direct]
    again = rows_from({"rows": stored}, {"ens": ens}, tmp_path / "x.json")
    assert [x["ens:p"] for x in again] == pytest.approx([x["ens:p"] for x in direct], abs=2e-4)
    assert [x["ens"] for x in again] == [x["ens"] for x in direct]
    # refused, by name, before anything is written
    r = cli("judge-ensemble", "--judges", str(shipped), "--calibration-data", str(data), "--out", str(tmp_path / "e1"))
    assert r.returncode != 0 and "give two or more different judge folders" in r.stderr and "Traceback" not in r.stderr
    r = cli(
        "judge-ensemble",
        "--judges",
        str(shipped),
        str(nxt),
        "--calibration-data",
        str(tmp_path),
        "--out",
        str(tmp_path / "e2"),
    )
    assert r.returncode != 0 and "no LeRobot dataset there" in r.stderr and not (tmp_path / "e2").exists()
    # judge-eval scores the ensemble like a trained judge: its members' probabilities mixed, its own threshold (an
    # ensemble of one member at the member's threshold is that member), and its card gains the agreement section
    from echoarena.judge import evaluate_judge

    for member in (FrameJudge.from_pretrained(shipped), FrameJudge.from_pretrained(nxt)):
        alone = JudgeEnsemble(
            [FrameJudge.from_pretrained(shipped), FrameJudge.from_pretrained(nxt)],
            [1.0 if member.path == str(shipped) else 0.0, 0.0 if member.path == str(shipped) else 1.0],
            member.threshold,
        )
        assert evaluate_judge(alone, [str(data)])["overall"] == evaluate_judge(member, [str(data)])["overall"]
    r = cli("judge-eval", "--judge", str(out), "--data", str(data), "--card")
    assert r.returncode == 0, r.stderr
    ev = json.loads((out / "judge_eval.json").read_text())
    assert ev["overall"]["episodes"] == 2 and ev["judge"] == str(out)
    card = (out / "README.md").read_text()
    assert "## Agreement with ground truth on held-out twin episodes" in card and "| this ensemble |" in card
    assert judge_digest(out) == digest_before_eval  # the card and the scores are not part of what judges
    # a leaderboard whose judge is the ensemble
    cfg = LeaderboardConfig(
        name="ens",
        policies=["servo-expert", "servo-lost"],
        tasks=[TASK],
        episodes=1,
        twin_episodes=1,
        seed=300,
        judge=str(out),
        backend="inline",
        bootstrap=20,
        batch=4,
    )
    res = run_leaderboard(cfg, tmp_path / "lb", progress=False)
    arena = [r for r in load_rows(tmp_path / "lb") if r["env"] != "twin"]
    assert len(arena) == 2 and all(r["judge"]["judge"] == "frames" for r in arena)
    assert res["model_ids"]["judge"].endswith(f"sha256:{judge_digest(out)}")

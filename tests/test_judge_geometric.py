"""The geometric judge: the twin rubric's tests on where the objects are *seen*, checked against MuJoCo.

It reads no simulator state, so everything here compares what it reads off real rendered twin frames with the
simulator's own answer: where each object is, whether an episode succeeded, and that a cube still in the closed hand
above the plate is not called placed (the commanded joints tell it so).
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from echoarena.arena import EpisodeSpec, TwinEnvironment, run_episodes
from echoarena.judge.ensemble import is_judge_folder, load_judge
from echoarena.judge.geometric import (
    GEOMETRIC_FILE,
    REST_Z,
    GeometricJudge,
    GeometricJudgeConfig,
    _positions,
    write_geometric_judge,
)
from echoarena.twin.calibration import twin_calibration
from echoarena.twin.env import TwinEnv
from echoarena.twin.scene import CUBE_HALF
from echoarena.twin.tasks import STAGES, TASKS
from policies import registry


def test_each_task_object_is_found_within_a_centimetre_of_where_mujoco_has_it():
    cfg = GeometricJudgeConfig()
    calib = twin_calibration(cfg.image_size)[cfg.camera]
    errors = {}
    for task, spec in TASKS.items():
        for seed in range(3):
            with TwinEnv(task) as env:
                img = env.reset(seed).images[cfg.camera]
                for n in dict.fromkeys([*spec.sources, spec.destination]):
                    fixed = n in ("plate", "target")
                    p = _positions(img[None], {n: REST_Z.get(n, CUBE_HALF)}, calib, cfg.min_pixels, fixed=fixed)[n]
                    errors[(task, seed, n)] = float(np.hypot(*(p[0, :2] - env.object_pose(n)[0][:2])))
    far = {k: round(v, 4) for k, v in errors.items() if not v < 0.01}
    assert not far, f"seen more than 1 cm from MuJoCo's position: {far}"


def _episodes(task: str, policies: list[str], seeds: list[int], judge: GeometricJudge):
    specs = [EpisodeSpec(task, s, p) for p in policies for s in seeds]
    return run_episodes(
        TwinEnvironment(), specs, lambda s: registry.make(s.policy, s.seed), frame_every=3, keep_steps=judge.steps_read
    )


@pytest.mark.slow
@pytest.mark.parametrize("task", ["pick_place_red", "push_blue_target"])
def test_its_verdicts_on_the_twins_rendered_episodes_are_mujocos(task):
    judge = GeometricJudge(GeometricJudgeConfig())
    recs = _episodes(task, ["servo-expert", "servo-lost"], [3, 4], judge)
    verdicts = judge.judge([(r.frames, r.spec.task, r.commands) for r in recs])
    truth = [bool(r.outcome["success"]) for r in recs]
    assert set(truth) == {True, False}, f"the scenes chosen no longer give both outcomes: {truth}"
    decided = [(v["success"], t) for v, t in zip(verdicts, truth, strict=True) if not v["unsure"]]
    assert len(decided) >= 3, verdicts
    assert all(p == t for p, t in decided), list(zip(verdicts, truth, strict=True))
    for v, t in zip(verdicts, truth, strict=True):
        assert v["judge"] == "geometric" and 0 <= v["p_success"] <= 1
        if t:  # a success passed every stage before it
            assert v["stages"]["reach_source"] == 1.0 and v["partial_credit"] > 0.5 or v["unsure"]


@pytest.mark.slow
def test_a_cube_still_held_above_the_plate_is_not_placed_and_the_commands_are_what_tell():
    # One read frame decides here: the cut's last frames before it show the cube higher still, where its line of
    # sight, the hand taken to be open, would miss the plate anyway.
    judge = GeometricJudge(GeometricJudgeConfig(hold_frames=1))
    rec = _episodes("pick_place_red", ["servo-expert"], [3], judge)[0]
    assert rec.outcome["success"], "the expert no longer succeeds on this scene"
    # Replay its commands in MuJoCo (deterministic) to find the last step where the closed hand holds the cube a
    # few centimetres over the plate, lowering it: the episode cut there has not succeeded.
    frames, cut = [], None
    with TwinEnv("pick_place_red") as env:
        frames.append(env.reset(3).images["side"])
        for t, a in enumerate(rec.commands):
            frames.append(env.step(np.asarray(a)).images["side"])
            cube, plate = env.object_pose("red_cube")[0], env.object_pose("plate")[0]
            if a[7] < 0.5 and np.hypot(*(cube[:2] - plate[:2])) < 0.03 and 0.05 < cube[2] < 0.08:
                cut = t + 1
                assert not env.outcome().stages["complete"]
            elif cut is not None:
                break
    assert cut is not None, "the expert never carried the cube high over the plate"
    frames, commands = {"side": frames[: cut + 1]}, np.asarray(rec.commands[:cut])
    v = judge.judge([(frames, "pick_place_red", commands)])[0]
    assert v["success"] is not True, v
    # The same frames, the hand taken to be open: the cube's line of sight meets the plate, so it looks placed — the
    # commanded gripper is what tells the two apart.
    opened = commands.copy()
    opened[:, 7] = 1.0
    assert judge.judge([(frames, "pick_place_red", opened)])[0]["success"] is True


def test_bad_settings_are_refused_by_name(tmp_path):
    for kw, field in [
        ({"num_frames": 1}, "num_frames"),
        ({"hold_frames": 30}, "hold_frames"),
        ({"margin": -0.1}, "margin"),
        ({"held_radius": float("nan")}, "held_radius"),
        ({"image_size": (0, 128)}, "image_size"),
        ({"min_pixels": 0}, "min_pixels"),
        ({"tasks": ["fold_towel"]}, "tasks"),
    ]:
        with pytest.raises(ValueError, match=field):
            GeometricJudgeConfig(**kw)
    with pytest.raises(ValueError, match="camera 'top'"):
        GeometricJudge(GeometricJudgeConfig(camera="top"))
    (tmp_path / GEOMETRIC_FILE).write_text(json.dumps({"config": {"num_frame": 8}}))
    with pytest.raises(ValueError, match=GEOMETRIC_FILE):
        GeometricJudge.from_pretrained(tmp_path)
    judge = GeometricJudge(GeometricJudgeConfig())
    frames = {"side": [np.zeros((128, 128, 3), np.uint8)] * 5}
    with pytest.raises(ValueError, match="commands"):
        judge.judge([(frames, "pick_place_red")])
    with pytest.raises(ValueError, match="commands"):
        judge.judge([(frames, "pick_place_red", np.zeros((4, 7)))])
    with pytest.raises(ValueError, match="96"):
        judge.judge([({"side": [np.zeros((96, 96, 3), np.uint8)] * 5}, "pick_place_red", np.zeros((4, 8)))])
    with pytest.raises(ValueError, match="task"):
        judge.judge([(frames, "fold_towel", np.zeros((4, 8)))])


def test_the_cli_writes_a_judge_folder_that_anything_taking_a_judge_reads(tmp_path, capsys):
    from echoarena.cli import main

    out = tmp_path / "geo"
    assert main(["judge-geometric", "--out", str(out), "--num-frames", "16", "--margin", "0.005"]) == 0
    assert json.loads((out / GEOMETRIC_FILE).read_text())["config"]["num_frames"] == 16
    assert is_judge_folder(out)
    judge = load_judge(out)
    assert isinstance(judge, GeometricJudge) and judge.config.margin == 0.005
    assert judge.steps_read(None, 90)[0] == 0 and judge.steps_read(None, 90)[-1] == 90
    (tmp_path / "trained").mkdir()
    (tmp_path / "trained" / "config.json").write_text("{}")
    with pytest.raises(ValueError, match="its own folder"):
        write_geometric_judge(tmp_path / "trained", GeometricJudgeConfig())
    from echoarena.judge import evaluate_judge

    with pytest.raises(FileNotFoundError, match="--world-model"):
        evaluate_judge(judge, ["data/none"], [str(tmp_path / "no-model")])


@pytest.mark.slow
def test_judge_eval_scores_it_on_a_rendered_dataset_and_writes_its_card(tmp_path, capsys):
    from echoarena.cli import main

    data, judge = tmp_path / "held", tmp_path / "geo"
    assert (
        main(
            ["twin", "generate", "--task", "push_blue_target", "--episodes", "4", "--seed", "800100"]
            + ["--out", str(data), "--quiet"]
        )
        == 0
    )
    assert main(["judge-geometric", "--out", str(judge)]) == 0
    capsys.readouterr()
    wm = "echoarena/models/twin-joint"  # the shipped world model replays them open loop: the frames an arena shows
    assert main(["judge-eval", "--judge", str(judge), "--data", str(data), "--world-model", wm, "--card"]) == 0
    ev = json.loads((judge / "judge_eval.json").read_text())
    assert ev["overall"]["episodes"] == 4 and ev["generated"][wm]["overall"]["episodes"] == 4
    a = ev["overall"]
    assert a["true_positive"] + a["true_negative"] + a["false_positive"] + a["false_negative"] == a["confident"]
    assert a["accuracy_confident"] is None or a["accuracy_confident"] >= 0.75
    card = (judge / "README.md").read_text()
    assert "# Geometric twin judge" in card and "judge-eval --judge" in card and "push_blue_target" in card
    assert f"through the world model `{wm}`" in card


@pytest.mark.slow
def test_a_leaderboard_judged_by_it_reads_the_arenas_frames_and_names_its_config(tmp_path):
    from echoarena.leaderboard import LeaderboardConfig, load_rows, run_leaderboard

    judge = tmp_path / "geo"
    write_geometric_judge(judge, GeometricJudgeConfig())
    cfg = LeaderboardConfig(
        name="geo",
        policies=["servo-expert", "servo-lost"],
        tasks=["pick_place_red"],
        episodes=1,
        twin_episodes=1,
        seed=300,
        judge=str(judge),
        backend="inline",
        bootstrap=10,
        batch=8,
    )
    res = run_leaderboard(cfg, tmp_path / "lb", progress=False)
    arena = [r for r in load_rows(tmp_path / "lb") if r["env"] == "joint"]
    assert len(arena) == 2 and all(r["judge"]["judge"] == "geometric" for r in arena)
    assert all(set(r["judge"]["stages"]) == set(STAGES) for r in arena)
    assert res["model_ids"]["judge"].startswith(f"{judge} sha256:")
    # the judge's settings are what it is: changed in place, the run refuses to mix its verdicts with the old ones
    rec = json.loads((judge / GEOMETRIC_FILE).read_text())
    rec["config"]["margin"] = 0.02
    (judge / GEOMETRIC_FILE).write_text(json.dumps(rec))
    with pytest.raises(ValueError, match="other weights"):
        run_leaderboard(cfg, tmp_path / "lb", progress=False)


@pytest.mark.slow
def test_a_source_smeared_over_the_deciding_frames_makes_it_unsure():
    from echoarena.twin.colours import colour_mask

    judge = GeometricJudge(GeometricJudgeConfig(garble_ratio=2.0))
    plain = GeometricJudge(GeometricJudgeConfig())
    rec = _episodes("push_blue_target", ["servo-expert"], [4], judge)[0]
    assert rec.outcome["success"], "the expert no longer pushes the cube home on this scene"
    frames = [None if f is None else f.copy() for f in rec.frames["side"]]
    ep = ({"side": frames}, "push_blue_target", rec.commands)
    assert judge.judge([ep])[0]["success"] is True and plain.judge([ep])[0]["success"] is True
    # A generated frame's failure: the cube drawn three times its size about where it is, in the last frames read
    blue = frames[0][colour_mask(frames[0], "blue_cube")][0]
    for i in judge.steps_read(None, len(frames) - 1)[-3:]:
        vs, us = np.nonzero(colour_mask(frames[i], "blue_cube"))
        cv, cu, r = int(vs.mean()), int(us.mean()), int(np.sqrt(len(vs)) * 0.9)
        frames[i][max(cv - r, 0) : cv + r + 1, max(cu - r, 0) : cu + r + 1] = blue
    assert judge.judge([ep])[0]["unsure"], "a smeared cube decided the verdict"
    assert plain.judge([ep])[0]["success"] is True  # its centroid did not move: only the area rule sees it

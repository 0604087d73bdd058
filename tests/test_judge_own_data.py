"""A frame judge for a lab's own tasks: trained from the command line on a dataset that is not the twin's (its own
camera name, image size, task texts and per-episode success only), judging by success alone, and scored on held-out
episodes per task text."""

from __future__ import annotations

import json

import numpy as np
import pytest

from echoarena.cli import main
from echoarena.data.lerobot_v3 import DatasetWriter, EpisodeData
from echoarena.judge import FrameJudge, JudgeTrainConfig, evaluate_judge, train_judge

SIZE = (32, 40)
TASKS = ("put the block in the bowl", "close the drawer")


def _episode(rng: np.random.Generator, success: bool, task: str, T: int = 10) -> EpisodeData:
    """A grey scene whose last frames show a bright patch where the episode succeeded (what a judge can learn)."""
    img = np.full((T, *SIZE, 3), 90, np.uint8) + rng.integers(0, 20, (T, *SIZE, 3), dtype=np.uint8)
    if success:
        img[T // 2 :, 8:20, 10:26] = (40, 220, 60)
    return EpisodeData(
        images={"front": img},
        state=rng.normal(size=(T, 4)).astype(np.float32),
        action=rng.normal(size=(T, 4)).astype(np.float32),
        task=task,
        extra={"success": bool(success)},
    )


def _writer(root) -> DatasetWriter:
    names = [f"q{i}" for i in range(4)]
    return DatasetWriter(
        root, fps=10, robot_type="lab_arm", cameras=("front",), image_size=SIZE, state_names=names, action_names=names
    )


def _dataset(root, seed: int, n: int = 12):
    rng = np.random.default_rng(seed)
    w = _writer(root)
    for i in range(n):
        w.add_episode(_episode(rng, success=i % 2 == 0, task=TASKS[(i // 2) % 2]))
    return root


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    root = tmp_path_factory.mktemp("lab")
    return {"train": _dataset(root / "train", 1), "val": _dataset(root / "val", 2), "root": root}


def test_a_judge_of_success_alone_from_a_labs_own_dataset(lab, capsys):
    out = lab["root"] / "judge"
    argv = ["train-judge", "--data", str(lab["train"]), "--val-data", str(lab["val"]), "--out", str(out)]
    assert main([*argv, "--steps", "60", "--batch-size", "8", "--quiet"]) == 0
    capsys.readouterr()
    made = json.loads((out / "judge.json").read_text())
    assert made["rubric"] == ["complete"] and made["tasks"] == sorted(TASKS)
    judge = FrameJudge.from_pretrained(out)
    assert judge.cameras == ["front"] and judge.stages == ["complete"] and judge.tasks == sorted(TASKS)
    ev = evaluate_judge(judge, [str(lab["val"])])
    assert set(ev["per_task"]) == set(TASKS) and ev["overall"]["episodes"] == 12
    # The patch is plain to see: forced verdicts on held-out episodes are right (measured 12 of 12).
    assert ev["overall"]["accuracy_all_forced"] >= 0.9, ev["overall"]
    frames = {"front": list(_episode(np.random.default_rng(5), True, TASKS[0]).images["front"])}
    (v,) = judge.judge([(frames, TASKS[0])])
    assert set(v["stages"]) == {"complete"} and v["partial_credit"] in (0.0, 1.0)
    assert v["unsure"] or v["success"] is True
    with pytest.raises(ValueError, match="this judge knows"):
        judge.judge([(frames, "fold the towel")])
    # judge-eval writes the card in the lab's terms: its view, its tasks, success alone
    assert main(["judge-eval", "--judge", str(out), "--data", str(lab["val"]), "--card"]) == 0
    card = (out / "README.md").read_text()
    assert card.startswith("# Frame judge") and "(6 of the front view, spread" in card
    assert "whether it succeeded" in card
    assert "recorded success" in card and "`close the drawer`" in card


def test_judge_input_errors_name_the_fix(lab, tmp_path):
    with pytest.raises(ValueError, match=r"no camera\(s\) \['side'\].*--cameras"):
        train_judge(
            JudgeTrainConfig(data=[str(lab["train"])], val_data=[str(lab["val"])], out=str(tmp_path), cameras=["side"]),
            progress=False,
        )
    w = _writer(tmp_path / "unlabelled")
    ep = _episode(np.random.default_rng(0), True, TASKS[0])
    ep.extra = {}
    w.add_episode(ep)
    with pytest.raises(ValueError, match="no labelled episodes.*next.success"):
        train_judge(
            JudgeTrainConfig(data=[str(tmp_path / "unlabelled")], val_data=[str(lab["val"])], out=str(tmp_path / "j")),
            progress=False,
        )


def _blind_dataset(root, seed: int, n: int = 24):
    """Episodes whose frames say nothing about the outcome: success is where the commands took the arm (the last
    joint's final target high), as when a world model draws the same picture whatever the actions did."""
    rng = np.random.default_rng(seed)
    w = _writer(root)
    for i in range(n):
        ok = i % 2 == 0
        ep = _episode(rng, success=False, task=TASKS[0])
        ep.action[:, 3] = np.linspace(0, 1.5 if ok else -1.5, len(ep.action)) + rng.normal(0, 0.1, len(ep.action))
        ep.extra = {"success": ok}
        w.add_episode(ep)
    return root


def test_a_judge_that_reads_the_commands_tells_outcomes_the_frames_do_not_show(tmp_path, capsys):
    train, val = _blind_dataset(tmp_path / "train", 1), _blind_dataset(tmp_path / "val", 2)
    common = ["--data", str(train), "--val-data", str(val), "--steps", "150", "--batch-size", "8", "--quiet"]
    assert main(["train-judge", *common, "--out", str(tmp_path / "frames")]) == 0
    assert main(["train-judge", *common, "--out", str(tmp_path / "cmd"), "--command-steps", "8"]) == 0
    capsys.readouterr()
    frames_only, reads = (FrameJudge.from_pretrained(tmp_path / j) for j in ("frames", "cmd"))
    assert reads.reads_commands and not frames_only.reads_commands
    forced = {j.path: evaluate_judge(j, [str(val)])["overall"]["accuracy_all_forced"] for j in (frames_only, reads)}
    assert forced[reads.path] >= 0.9 and forced[frames_only.path] <= 0.75, forced  # chance is 0.5
    ep = _blind_dataset(tmp_path / "one", 3, n=1)
    from echoarena.data.lerobot_v3 import LeRobotV3Dataset

    e = LeRobotV3Dataset(ep).episode(0)
    (v,) = reads.judge([(e.images, TASKS[0], e.action[:-1])])
    assert v["p_success"] > 0.5  # the one episode succeeded
    with pytest.raises(ValueError, match="reads each episode's commanded joints too"):
        reads.judge([(e.images, TASKS[0])])
    frames_only.judge([(e.images, TASKS[0], e.action[:-1])])  # a frames-only judge ignores them
    assert main(["judge-eval", "--judge", str(tmp_path / "cmd"), "--data", str(val), "--card"]) == 0
    card = (tmp_path / "cmd" / "README.md").read_text()
    assert "(6 of the front view, spread over the episode) and 8 of its commanded joint vectors" in card
    assert "- Command: `echoarena " in card and "command_mean" not in card  # the command line, not the net's config
    with pytest.raises(ValueError, match="--command-steps -1"):
        train_judge(
            JudgeTrainConfig(data=[str(train)], val_data=[str(val)], out=str(tmp_path / "x"), command_steps=-1),
            progress=False,
        )


def _where_dataset(root, seed: int, n: int = 16):
    """Episodes that differ only in *where* a green patch ends: in the frame's left part (success) or its right part
    (failure) — the same pixels either way, as a cube pushed beside the target or onto it."""
    rng = np.random.default_rng(seed)
    w = _writer(root)
    for i in range(n):
        ok = i % 2 == 0
        ep = _episode(rng, success=False, task=TASKS[0])
        y = int(rng.integers(6, SIZE[0] - 12))
        x = int(rng.integers(5, 11)) if ok else int(rng.integers(SIZE[1] - 17, SIZE[1] - 11))
        ep.images["front"][len(ep.images["front"]) // 2 :, y : y + 6, x : x + 6] = (40, 220, 60)
        ep.extra = {"success": ok}
        w.add_episode(ep)
    return root


def test_spatial_keypoints_are_each_channels_expected_position():
    import torch

    from echoarena.judge.model import spatial_keypoints

    fmap = torch.full((1, 2, 5, 9), -30.0)
    fmap[0, 0, 0, 8] = 30.0  # top right
    fmap[0, 1, 2, 4] = 30.0  # centre
    kp = spatial_keypoints(fmap).reshape(2, 2)
    assert torch.allclose(kp, torch.tensor([[1.0, -1.0], [0.0, 0.0]]), atol=1e-4), kp


def test_a_keypoint_judge_reads_where_an_object_ends(tmp_path, capsys):
    train, val = _where_dataset(tmp_path / "train", 1, n=24), _where_dataset(tmp_path / "val", 2)
    common = ["--data", str(train), "--val-data", str(val), "--steps", "120", "--batch-size", "8", "--quiet"]
    assert main(["train-judge", *common, "--out", str(tmp_path / "kp"), "--pool", "keypoints"]) == 0
    capsys.readouterr()
    kp = FrameJudge.from_pretrained(tmp_path / "kp")
    assert kp.net.config.pool == "keypoints"
    assert evaluate_judge(kp, [str(val)])["overall"]["accuracy_all_forced"] >= 0.9
    assert main(["judge-eval", "--judge", str(tmp_path / "kp"), "--data", str(val), "--card"]) == 0
    assert "spatial soft-argmax keypoints" in (tmp_path / "kp" / "README.md").read_text()
    with pytest.raises(SystemExit):
        main(["train-judge", *common, "--out", str(tmp_path / "x"), "--pool", "max"])
    assert "--pool: invalid choice: 'max'" in capsys.readouterr().err
    with pytest.raises(ValueError, match="--pool 'max'"):
        train_judge(JudgeTrainConfig(data=[str(train)], val_data=[str(val)], out=str(tmp_path / "y"), pool="max"))

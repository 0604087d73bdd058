"""A lab's own data as the arena: a world model trained on a non-twin dataset (other camera names, one image size that
is not the twin's) takes its views and size from that data, and ``rollout --env wm --scenes`` starts its episodes from
the dataset's own episodes — first frames, first state, task text — with camera names mapped for each policy."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from echoarena import robots
from echoarena.cli import main
from echoarena.data.lerobot_v3 import DatasetWriter, EpisodeData, LeRobotV3Dataset
from echoarena.scenes import SceneSet, parse_camera_map, parse_scene_episodes, source_view
from echoarena.wm.train import TrainConfig, train
from echoarena.wm.vae import TwinVAEConfig, train_vae
from storage import read_episode

CAMERAS = ("front", "gripper")
SIZE = (32, 48)  # not the twin's square, divisible by the tiny codec's 8× downsampling
TASKS = ("wipe the table", "open the drawer")


def write_lab_dataset(root: Path, episodes: int, seed: int, cameras=CAMERAS, size=SIZE, frames: int = 20) -> Path:
    """A small LeRobot v3.0 dataset written by the project's own writer, for a Panda with non-twin cameras: moving
    coloured bars on a grey background, joints drifting from a mid-range start, two tasks."""
    emb = robots.get("panda")
    lo, hi = emb.action_bounds()
    w = DatasetWriter(
        root,
        fps=10,
        robot_type="panda",
        cameras=cameras,
        image_size=size,
        state_names=emb.action_names,
        action_names=emb.action_names,
    )
    rng = np.random.default_rng(seed)
    H, W = size
    for e in range(episodes):
        start = lo + (hi - lo) * rng.uniform(0.3, 0.7, emb.action_dim)
        drift = rng.normal(0, 0.01, emb.action_dim)
        state = np.clip(start + np.arange(frames)[:, None] * drift, lo, hi).astype(np.float32)
        action = np.concatenate([state[1:], state[-1:]]).astype(np.float32)
        images = {}
        for k, c in enumerate(cameras):
            v = np.full((frames, H, W, 3), 90 + 40 * k, np.uint8)
            colour = rng.integers(0, 256, 3)
            for t in range(frames):
                x = (int(rng.integers(0, W // 2)) + t) % (W - 8)
                v[t, :, x : x + 8] = colour
            images[c] = v
        w.add_episode(EpisodeData(images, state, action, TASKS[e % 2], {"success": bool(e % 2)}))
    return root


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    root = tmp_path_factory.mktemp("lab")
    data = write_lab_dataset(root / "data", 3, seed=0)
    held = write_lab_dataset(root / "heldout", 3, seed=1)
    vae = root / "vae"
    train_vae([data], vae, TwinVAEConfig(steps=3, batch_size=4), progress=False)
    run = root / "wm"
    train(
        TrainConfig(
            data=[str(data)],
            out=str(run),
            vae=str(vae),
            preset="tiny",
            cache=str(root / "cache"),
            steps=2,
            ckpt_every=2,
            val_every=2,
            val_clips=2,
        ),
        progress=False,
    )
    return {"root": root, "data": data, "heldout": held, "vae": vae, "model": run / "model"}


def test_the_data_not_the_preset_sets_views_and_size(lab):
    meta = json.loads((lab["model"] / "echoarena.json").read_text())
    assert meta["cameras"] == list(CAMERAS) and meta["image_size"] == list(SIZE)  # the tiny preset says 2 × 32²
    from echoarena.wm.world_model import WorldModel

    wm = WorldModel.from_pretrained(lab["model"])
    ds = LeRobotV3Dataset(lab["heldout"])
    first = {c: ds.video(0, c)[0] for c in CAMERAS}
    arr = ds.arrays(0)
    states = wm.start([first], [arr["observation.state"][0]], [0], recorded=True)
    res = wm.step(states, [arr["action"][:3]])
    assert res[0].frames.shape == (3, 2, *SIZE, 3)


def test_training_sets_must_agree_and_fit_the_codec(lab):
    root = lab["root"]
    one_view = write_lab_dataset(root / "one-view", 2, seed=3, cameras=("front",))
    other_size = write_lab_dataset(root / "other-size", 2, seed=4, size=(40, 48))
    odd = write_lab_dataset(root / "odd", 2, seed=5, size=(36, 48))

    def cfg(data, val=(), out="x"):
        return TrainConfig(
            data=[str(d) for d in data],
            val_data=[str(v) for v in val],
            out=str(root / out),
            vae=str(lab["vae"]),
            preset="tiny",
            cache=str(root / "cache"),
            steps=1,
        )

    with pytest.raises(ValueError, match=r"one-view.*lacks the view\(s\) \['gripper'\]"):
        train(cfg([lab["data"]], [one_view]), progress=False)
    with pytest.raises(ValueError, match=r"has the view\(s\) \['gripper'\] beside \['front'\]"):
        train(cfg([one_view, lab["data"]]), progress=False)
    with pytest.raises(ValueError, match=r"other-size: frames are 40x48, .*data's are 32x48"):
        train(cfg([lab["data"]], [other_size]), progress=False)
    with pytest.raises(ValueError, match=r"frames are 36x48, which the codec's 8x downsampling does not divide"):
        train(cfg([odd]), progress=False)


def test_rollout_from_dataset_scenes_through_the_cli(lab, capsys):
    out = lab["root"] / "rollout"
    args = [
        "rollout",
        "--policy",
        "random-walk",
        "--env",
        "wm",
        "--model",
        str(lab["model"]),
        "--scenes",
        str(lab["heldout"]),
        "--scene-episodes",
        "0,1",
        "--episode-steps",
        "18",
        "--seed",
        "5",
        "--out",
        str(out),
    ]
    assert main(args) == 0
    rows = [json.loads(x) for x in (out / "summary.jsonl").read_text().splitlines()]
    ds = LeRobotV3Dataset(lab["heldout"])
    assert [(r["scene"], r["task"], r["seed"]) for r in rows] == [(0, TASKS[0], 5), (1, TASKS[1], 6)]
    for r in rows:
        assert r["failure"] is None and r["steps"] == 18 and r["success"] is None  # no twin: nothing judged it
        ep = read_episode(out / r["mcap"], decode=True)
        assert (
            ep.steps == 18 and ep.meta["instruction"] == TASKS[r["scene"] % 2] and ep.meta["scene"] == str(r["scene"])
        )
        assert ep.cameras == list(CAMERAS)
        for c in CAMERAS:  # frame 0 is the dataset episode's own first frame (through the log's JPEG)
            first = ds.video(r["scene"], c)[0].astype(float)
            other = ds.video(1 - r["scene"], c)[0].astype(float)
            got = np.asarray(ep.initial_frames[c], float)
            assert np.abs(got - first).mean() < 6 < np.abs(got - other).mean()
        state0 = ds.arrays(r["scene"])["observation.state"][0]
        assert np.abs(ep.commands[0] - state0).max() < 0.2  # the walk starts from the scene's first state
    capsys.readouterr()
    assert main(args) == 0 and capsys.readouterr().out == ""  # resumes: nothing to run again


def test_rollout_scene_flags_are_checked(lab, capsys):
    base = ["rollout", "--policy", "random-walk", "--out", str(lab["root"] / "bad")]
    model = ["--env", "wm", "--model", str(lab["model"])]
    one_view = write_lab_dataset(lab["root"] / "scenes-one-view", 1, seed=7, cameras=("front",))
    cases = [
        ([*base, "--scenes", str(lab["heldout"]), "--episode-steps", "5"], "--scenes: dataset scenes start world"),
        ([*base, "--env", "wm", "--scenes", str(lab["heldout"])], "--episode-steps: give how many control steps"),
        ([*base, *model, "--scenes", str(lab["heldout"]), "--episode-steps", "5", "--task", "x"], "--task: with"),
        ([*base, *model, "--task", "push_blue_target", "--episodes", "1"], "the twin renders a Panda from its side"),
        ([*base, *model, "--scenes", str(one_view), "--episode-steps", "5"], "which camera shows the model's view"),
        ([*base, *model, "--scenes", str(lab["heldout"]), "--episode-steps", "5", "--scene-episodes", "0,9"], "0 to 2"),
        (
            [*base, *model, "--scenes", str(lab["heldout"]), "--episode-steps", "5", "--episodes", "2"]
            + ["--camera-map", "a=side"],
            "'side'",
        ),
    ]
    for args, message in cases:
        capsys.readouterr()
        assert main(args) == 2, args
        err = capsys.readouterr().err
        assert err.startswith("echoarena: error:") and message in err, (args, err)


def test_scene_cameras_and_policy_views_are_mapped(lab):
    """A dataset that names its cameras otherwise maps them onto the model's; a policy asking for openpi's or
    LeRobot's names gets the model's views, not zero-filled ones."""
    from echoarena.arena import EpisodeSpec, WorldModelEnvironment, resize_frame, run_episodes
    from echoarena.wm.world_model import WorldModel
    from policies.random_walk import RandomWalkPolicy

    renamed = write_lab_dataset(lab["root"] / "renamed", 1, seed=6, cameras=("cam_high", "cam_hand"))
    wm = WorldModel.from_pretrained(lab["model"])
    cmap = parse_camera_map("cam_high=front,observation.images.cam_hand=gripper,base_0_rgb=front")
    scenes = SceneSet(renamed, 1, wm.cameras, wm.image_size, wm.embodiment, cmap)
    assert scenes.sources == {"front": "cam_high", "gripper": "cam_hand"}
    seen = []

    class Looking(RandomWalkPolicy):
        def infer(self, obs):
            seen.append(obs)
            return super().infer(obs)

    env = WorldModelEnvironment(wm, scenes=scenes)
    spec = EpisodeSpec(scenes.instruction(0), 0, "looking", scene=0, length=15)
    views = ("base_0_rgb", "observation.images.gripper", "elsewhere")
    [rec] = run_episodes(env, [spec], lambda s: Looking(wm.embodiment, views=views), camera_map=cmap)
    first = LeRobotV3Dataset(renamed).video(0, "cam_high")[0]
    obs = seen[0]
    assert obs.instruction == TASKS[0]  # its frames at the policy's own size, as every policy gets them
    assert np.array_equal(obs.frames["base_0_rgb"][0], resize_frame(first, obs.frames["base_0_rgb"].shape[1:3]))
    assert obs.view_mask == {"base_0_rgb": True, "observation.images.gripper": True, "elsewhere": False}
    np.testing.assert_allclose(obs.state, LeRobotV3Dataset(renamed).arrays(0)["observation.state"][0], atol=1e-6)
    assert rec.steps == 15 and rec.outcome is None


def test_small_parsers():
    assert parse_scene_episodes(None, 4) == 4 and parse_scene_episodes("3", 4) == 3
    assert parse_scene_episodes("0,3,5", 4) == [0, 3, 5] and parse_scene_episodes("5,", 4) == [5]
    assert parse_scene_episodes([1, 2], 4) == [1, 2]
    with pytest.raises(ValueError, match="--scene-episodes 'a'"):
        parse_scene_episodes("a", 4)
    with pytest.raises(ValueError, match="NAME=MODEL_VIEW"):
        parse_camera_map("front")
    assert source_view("observation.images.front", ["front"], {}) == "front"
    assert source_view("base_0_rgb", ["front"], {"base_0_rgb": "front"}) == "front"
    assert source_view("side", ["front"], {}) is None


def test_leaderboard_on_dataset_scenes(lab):
    """Held-out dataset episodes as a leaderboard's scenes: each policy once per scene, the scenes' task texts as
    tasks, no twin and no twin judge (undecided without a named judge), measured rates as the ground truth."""
    from echoarena.leaderboard import LeaderboardConfig, run_leaderboard

    root = lab["root"] / "lb"
    root.mkdir()
    truth = root / "measured.csv"
    truth.write_text(
        "policy,task,successes,trials\n"
        + "".join(f"{p},{t},{k},10\n" for p, k in (("random-walk", 1), ("servo-expert", 6)) for t in TASKS)
    )
    heldout = Path(lab["heldout"])
    (root / "lb.toml").write_text(
        f"""name = "lab"
policies = ["random-walk", "servo-expert"]
twin_episodes = 0
ground_truth = "measured.csv"
scenes = "{heldout}"
scene_episodes = [0, 1, 2]
episode_steps = 16
backend = "inline"
frame_every = 1
bootstrap = 50
camera_map = {{ base_0_rgb = "front" }}
world_models = [{{ id = "lab", path = "{lab["model"]}" }}]
"""
    )
    cfg = LeaderboardConfig.from_file(root / "lb.toml")
    assert cfg.tasks == sorted(TASKS) and cfg.scene_plan() == {TASKS[1]: [1], TASKS[0]: [0, 2]}
    res = run_leaderboard(cfg, root / "out", progress=False)
    rows = [json.loads(x) for x in (root / "out" / "episodes.jsonl").read_text().splitlines()]
    assert sorted((r["policy"], r["scene"]) for r in rows) == [
        (p, e) for p in ("random-walk", "servo-expert") for e in range(3)
    ]
    walk = [r for r in rows if r["policy"] == "random-walk"]
    assert all(r["steps"] == 16 and r["success"] is None and r["unsure"] and r["judge"] is None for r in walk)
    servo = [r for r in rows if r["policy"] == "servo-expert"]  # it knows only the twin's tasks: refused at reset
    assert all(r["steps"] == 0 and r["success"] is False and "twin's tasks" in r["failure"] for r in servo)
    assert res["model_ids"]["judge"].startswith("none") and res["judge_quality"] is None
    assert "no judge" in (root / "out" / "report.md").read_text()
    ep = read_episode(root / "out" / walk[0]["mcap"], decode=True)
    assert ep.meta["instruction"] == walk[0]["task"] == TASKS[walk[0]["scene"] % 2]
    # a twin-only setting is refused by name
    bad = dict(name="x", policies=["random-walk", "servo-expert"], scenes=str(heldout), episode_steps=5, episodes=3)
    with pytest.raises(ValueError, match="twin_episodes: the scenes come from"):
        LeaderboardConfig(**bad)
    with pytest.raises(ValueError, match="tasks: 'pick_place_red' is no scene's task"):
        LeaderboardConfig(**bad, twin_episodes=0, tasks=["pick_place_red"])
    with pytest.raises(ValueError, match="scene_episodes: 12 — .* has episodes 0 to 2"):
        LeaderboardConfig(**(bad | {"episodes": 12}), twin_episodes=0)


def test_serve_takes_the_models_views_and_refuses_a_twin_scene(lab, tmp_path):
    """The service serves a model of non-twin views at its own size from uploaded frames; a twin task's scene is
    refused by name (the twin cannot render those views)."""
    import socket
    import threading
    import time

    import uvicorn

    from api.service import ServiceConfig, create_app
    from echoarena.remote import HTTPEnvironment
    from echoarena.wm.world_model import WorldModel
    from echoarena_client import ArenaClient, ArenaError
    from storage import EpisodeIndex

    wm = WorldModel.from_pretrained(lab["model"])
    index = EpisodeIndex(tmp_path / "index.sqlite")
    app = create_app({"lab": wm}, ServiceConfig(store=str(tmp_path)), index=index)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="error"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    try:
        for _ in range(200):
            if server.started:
                break
            time.sleep(0.05)
        c = ArenaClient(f"http://127.0.0.1:{port}", index.create_key("k"))
        [info] = c.models()
        assert info["cameras"] == list(CAMERAS) and info["image_size"] == list(SIZE)
        ds = LeRobotV3Dataset(lab["heldout"])
        first = {cam: ds.video(0, cam)[0] for cam in CAMERAS}
        s = c.create_session(frames=first, joints=ds.arrays(0)["observation.state"][0], instruction=TASKS[0])
        r = c.step(s["session"], ds.arrays(0)["action"][:15])
        assert {k: np.asarray(v).shape for k, v in r["frames"].items()} == {cam: (15, *SIZE, 3) for cam in CAMERAS}
        with pytest.raises(ArenaError) as e:
            c.create_session(task="pick_place_red")
        assert e.value.status == 422 and "side and wrist cameras" in str(e.value)
        # a leaderboard over HTTP needs a robot this client knows; a model of another one is refused by name
        wm.embodiment = dataclasses.replace(wm.embodiment, name="lab-arm")
        with pytest.raises(ValueError, match="drives the robot 'lab-arm'.*local path"):
            HTTPEnvironment(c)
    finally:
        server.should_exit = True
        thread.join(timeout=30)

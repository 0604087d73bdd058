"""A lab's own robot and data, end to end through the command line alone: a dataset the project writes for a robot
that is not the twin's Panda (a 3-joint MJCF arm with one finger: 4 action channels) with one camera named
``cam_high`` at 32×48 and two task texts, then ``data info`` → ``train-vae`` → ``train`` (tiny) → ``fidelity`` →
``train-judge`` → ``rollout --env wm --scenes`` with a policy served over the openpi protocol (a real websocket
server on loopback, asking for openpi's camera name) → a leaderboard with measured real-world rates as its ground
truth → ``serve`` loading the model in its own process and publishing the leaderboard's episodes for people to
label."""

from __future__ import annotations

import json
import signal
import urllib.request

import numpy as np
import pytest

from echoarena import robots
from echoarena.cli import main
from echoarena.data.lerobot_v3 import DatasetWriter, EpisodeData
from policies.openpi import OpenPIServer
from policies.random_walk import RandomWalkPolicy

pytestmark = pytest.mark.slow
SIZE = (32, 48)
CAMERA = "cam_high"
TASKS = ("stack the blocks", "push the lever")


def _write(root, xml, episodes: int, seed: int, frames: int = 18):
    """Episodes of the MJCF arm: joints drifting from mid-range, a grey scene with a moving bar, and a bright patch
    in the last frames of the episodes that succeed (so a judge has something to learn)."""
    emb = robots.from_file(xml, gripper_joints="finger")
    lo, hi = emb.action_bounds()
    w = DatasetWriter(
        root,
        fps=10,
        robot_type="tinyarm",
        cameras=(CAMERA,),
        image_size=SIZE,
        state_names=emb.action_names,
        action_names=emb.action_names,
    )
    rng = np.random.default_rng(seed)
    for e in range(episodes):
        start = lo + (hi - lo) * rng.uniform(0.3, 0.7, emb.action_dim)
        state = np.clip(start + np.arange(frames)[:, None] * rng.normal(0, 0.01, emb.action_dim), lo, hi)
        state = state.astype(np.float32)
        action = np.concatenate([state[1:], state[-1:]]).astype(np.float32)
        v = np.full((frames, *SIZE, 3), 100, np.uint8)
        for t in range(frames):
            x = (3 * t + 5 * e) % (SIZE[1] - 8)
            v[t, :, x : x + 6] = (200, 60, 60)
        success = e % 2 == 0
        if success:
            v[frames // 2 :, 4:14, 30:44] = (40, 220, 60)
        w.add_episode(EpisodeData({CAMERA: v}, state, action, TASKS[(e // 2) % 2], {"success": success}))
    return root


def test_a_labs_robot_and_data_through_the_cli_alone(tmp_path, capsys):
    from test_kinematics import TINY_MJCF  # pytest puts tests/ on sys.path

    from api.local_service import free_port, start_service
    from echoarena_client import ArenaClient

    xml = tmp_path / "tinyarm.xml"
    xml.write_text(TINY_MJCF)
    data, held = _write(tmp_path / "data", xml, 6, seed=0), _write(tmp_path / "heldout", xml, 4, seed=1)

    def run(*argv: str) -> str:
        capsys.readouterr()
        assert main([str(a) for a in argv]) == 0, argv
        return capsys.readouterr().out

    info = json.loads(run("data", "info", data))
    assert info["robot_type"] == "tinyarm" and info["success_rate"] == 0.5
    assert info["cameras"] == [CAMERA]
    vae, wm = tmp_path / "vae", tmp_path / "wm"
    run("train-vae", "--data", data, "--out", vae, "--steps", "3", "--batch-size", "4")
    run(
        *("train", "--preset", "tiny", "--data", data, "--val-data", held, "--vae", vae),
        *("--embodiment", xml, "--gripper-joints", "finger", "--steps", "2", "--ckpt-every", "2"),
        *("--cache", tmp_path / "cache", "--out", wm, "--quiet"),
    )
    model = wm / "model"
    meta = json.loads((model / "echoarena.json").read_text())
    assert meta["cameras"] == [CAMERA] and meta["image_size"] == list(SIZE) and meta["robot"]["urdf"]
    xml.unlink()  # the model carries its robot from here on
    run("fidelity", "--model", model, "--data", held, "--rounds", "1", "--out", tmp_path / "fid.json", "--quiet")
    fid = json.loads((tmp_path / "fid.json").read_text())["summary"]
    assert np.isfinite(fid["psnr_model_step15"]) and "object_iou_model_step15" not in fid  # no twin colour masks
    judge = tmp_path / "judge"
    run("train-judge", "--data", data, "--val-data", held, "--out", judge, "--steps", "30", "--batch-size", "8")
    assert json.loads((judge / "judge.json").read_text())["tasks"] == sorted(TASKS)

    emb = robots.Embodiment.from_dict(meta["robot"], root=model)
    seen: list = []

    class Served(RandomWalkPolicy):  # what the lab's checkpoint would be behind its openpi server
        def infer(self, obs):
            seen.append({k: (v.shape, bool(v.any())) for k, v in obs.frames.items()})
            return super().infer(obs)

    with OpenPIServer(lambda seed: Served(emb, seed=seed, horizon=5, views=("base_0_rgb",))) as srv:
        policy = f"{srv.uri}?views=base_0_rgb&size=32x32&horizon=5"
        out = tmp_path / "rollout"
        run(
            *("rollout", "--env", "wm", "--model", model, "--scenes", held, "--scene-episodes", "2"),
            *("--episode-steps", "10", "--policy", policy, "--camera-map", f"base_0_rgb={CAMERA}", "--out", out),
        )
        rows = [json.loads(x) for x in (out / "summary.jsonl").read_text().splitlines()]
        assert [(r["scene"], r["failure"], r["steps"]) for r in rows] == [(0, None, 10), (1, None, 10)]
        assert seen and all(s == {"base_0_rgb": ((1, 32, 32, 3), True)} for s in seen)  # the model's view, mapped

        lb = tmp_path / "lb"
        lb.mkdir()
        (lb / "measured.csv").write_text(
            "policy,task,successes,trials\n"
            + "".join(f"{p},{t},{k},20\n" for p, k in (("random-walk", 2), (policy, 11)) for t in TASKS)
        )
        (lb / "lab.toml").write_text(
            f"""name = "lab"
policies = ["random-walk", "{policy}"]
twin_episodes = 0
ground_truth = "measured.csv"
scenes = "{held}"
scene_episodes = 4
episode_steps = 10
judge = "{judge}"
backend = "inline"
bootstrap = 50
camera_map = {{ base_0_rgb = "{CAMERA}" }}
world_models = [{{ id = "lab", path = "{model}" }}]
"""
        )
        run("leaderboard", "--config", lb / "lab.toml", "--out", lb / "out", "--quiet")
    episodes = [json.loads(x) for x in (lb / "out" / "episodes.jsonl").read_text().splitlines()]
    assert len(episodes) == 8 and all(e["failure"] is None and e["judge"] is not None for e in episodes)
    results = json.loads((lb / "out" / "results.json").read_text())
    assert "measured.csv" in json.dumps(results) and {r["policy"] for r in episodes} == {"random-walk", policy}
    report = (lb / "out" / "report.md").read_text()
    assert "measured.csv" in report and "Pearson" in report

    port, store = free_port(), tmp_path / "store"
    extra = ("--model", str(model), "--leaderboard", str(lb / "out"), "--precision", "bf16")
    proc = start_service(store, port, "lab", tmp_path / "key", *extra, timeout_s=120)
    try:
        key = (tmp_path / "key").read_text().strip()
        c = ArenaClient(f"http://127.0.0.1:{port}", key)
        [served] = c.models()
        assert served["cameras"] == [CAMERA] and served["image_size"] == list(SIZE)
        assert served["precision"] == "bf16"  # `serve --precision bf16`, said where a client can see it
        assert served["detail_carry"] == 0.2  # the default decoding, said the same way
        assert served["detail_carry"] == 0.2  # the default decoding, said the same way
        # the annotation page's list: the lab's tasks, scored success or not, blind to the policy
        req = urllib.request.Request(
            f"http://127.0.0.1:{port}/v1/leaderboards/out/episodes", headers={"Authorization": f"Bearer {key}"}
        )
        with urllib.request.urlopen(req) as r:
            listed = json.loads(r.read())
        assert len(listed) == 8 and {e["rubric"] for e in listed} == {"binary"}
        assert {e["instruction"] for e in listed} == set(TASKS) and policy not in json.dumps(listed)
        label = json.dumps({"rubric": "binary", "stage": 1}).encode()
        req = urllib.request.Request(
            f"http://127.0.0.1:{port}/v1/leaderboards/out/episodes/{listed[0]['id']}/labels",
            data=label,
            headers={"Authorization": f"Bearer {key}", "Content-Type": "application/json"},
            method="POST",
        )
        with urllib.request.urlopen(req) as r:
            assert r.status == 200
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=60)

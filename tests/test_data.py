"""LeRobot v3.0 datasets: round trip, generation (balanced, resumable, interrupted), clips, bad input."""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from echoarena.data.clips import ClipSampler
from echoarena.data.lerobot_v3 import DatasetError, DatasetWriter, EpisodeData, LeRobotV3Dataset
from echoarena.twin.generate import GenerateConfig, generate

SIZE = (32, 48)


def _writer(root, **kw):
    names = [f"j{i}" for i in range(3)]
    return DatasetWriter(
        root,
        fps=10,
        robot_type="test",
        cameras=("side", "wrist"),
        image_size=SIZE,
        state_names=names,
        action_names=names,
        **kw,
    )


def _episode(rng, T=12, task="do it"):
    # Smooth images so H.264 at crf 18 reproduces them closely.
    y, x = np.mgrid[: SIZE[0], : SIZE[1]]
    imgs = {
        c: np.stack(
            [np.stack([(x * 4 + t * 9 + o) % 256, (y * 5) % 256, np.full_like(x, 40 + t * 10)], -1) for t in range(T)]
        ).astype(np.uint8)
        for o, c in ((0, "side"), (80, "wrist"))
    }
    return EpisodeData(
        images=imgs,
        state=rng.normal(size=(T, 3)).astype(np.float32),
        action=rng.normal(size=(T, 3)).astype(np.float32),
        task=task,
        extra={"success": bool(rng.random() < 0.5), "partial_credit": 0.75, "seed": 3},
    )


def test_round_trip_and_append(tmp_path):
    rng = np.random.default_rng(0)
    w = _writer(tmp_path / "ds")
    eps = [_episode(rng, 12, "a"), _episode(rng, 9, "b")]
    for e in eps:
        w.add_episode(e)
    w2 = _writer(tmp_path / "ds")  # reopen and append
    eps.append(_episode(rng, 7, "a"))
    w2.add_episode(eps[-1])
    ds = LeRobotV3Dataset(tmp_path / "ds")
    assert len(ds) == 3 and ds.num_frames == 28 and ds.tasks == ["a", "b"]
    assert ds.info["total_frames"] == 28 and ds.info["splits"] == {"train": "0:3"}
    for i, e in enumerate(eps):
        back = ds.episode(i)
        np.testing.assert_array_equal(back.state, e.state)
        np.testing.assert_array_equal(back.action, e.action)
        assert back.task == e.task and back.extra["partial_credit"] == 0.75
        for c in ("side", "wrist"):
            err = np.abs(back.images[c].astype(int) - e.images[c]).mean(axis=(1, 2, 3))
            shifted = np.abs(back.images[c][1:].astype(int) - e.images[c][:-1]).mean(axis=(1, 2, 3))
            assert err.max() < 6.0 and (err[1:] < shifted).all()  # lossy, but every frame is the right frame
    # Global frame index is contiguous across episodes, as LeRobot requires.
    idx = np.concatenate(
        [pq.read_table(p).column("index").to_numpy() for p in sorted((tmp_path / "ds/data").glob("*/*.parquet"))]
    )
    np.testing.assert_array_equal(idx, np.arange(28))
    stats = ds.stats()
    assert stats["observation.images.side"]["mean"][0][0][0] > 0 and stats["action"]["count"] == [28]
    assert np.allclose(stats["observation.state"]["mean"], np.concatenate([e.state for e in eps]).mean(0), atol=1e-6)


def test_bad_input_is_named(tmp_path):
    rng = np.random.default_rng(1)
    with pytest.raises(DatasetError, match="meta/info.json is missing"):
        LeRobotV3Dataset(tmp_path)
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk/file.txt").write_text("x")
    with pytest.raises(DatasetError, match="not empty and is not a dataset"):
        _writer(tmp_path / "junk")
    w = _writer(tmp_path / "ds")
    bad = _episode(rng)
    bad.action[2, 1] = np.nan
    with pytest.raises(ValueError, match="action contains NaN"):
        w.add_episode(bad)
    bad = _episode(rng)
    bad.images["side"] = bad.images["side"][:, :8]
    with pytest.raises(ValueError, match=r"images\['side'\]"):
        w.add_episode(bad)
    w.add_episode(_episode(rng))
    # Different features cannot be appended to an existing dataset.
    names = ["a", "b"]
    with pytest.raises(DatasetError, match="other features"):
        DatasetWriter(
            tmp_path / "ds",
            fps=10,
            robot_type="t",
            cameras=("side",),
            image_size=SIZE,
            state_names=names,
            action_names=names,
        )
    # A corrupt video names its file.
    mp4 = next((tmp_path / "ds/videos/observation.images.wrist").glob("*/*.mp4"))
    mp4.write_bytes(mp4.read_bytes()[:200])
    ds = LeRobotV3Dataset(tmp_path / "ds")
    with pytest.raises(DatasetError, match=r"file-000\.mp4"):
        ds.video(0, "wrist")
    ds.video(0, "side")  # the other camera is fine
    with pytest.raises(KeyError, match="camera 'top' is not in this dataset"):
        ds.video(0, "top")


def test_generate_balanced_and_clips(tmp_path):
    cfg = GenerateConfig(tasks=("pick_place_red",), episodes=4, out=tmp_path / "ds", workers=1, image_size=SIZE)
    summary = generate(cfg, progress=False)
    assert summary["tasks"]["pick_place_red"]["success"] == 2 and summary["tasks"]["pick_place_red"]["failure"] == 2
    assert summary["view_frames_per_second_total"] > 0
    ds = LeRobotV3Dataset(tmp_path / "ds")
    assert sum(r["success"] for r in ds.episodes) == 2 and len(ds) == 4
    for r in ds.episodes:  # labels are the twin's judgement, and the scene can be rebuilt from the seed
        assert r["partial_credit"] == 1.0 if r["success"] else r["partial_credit"] < 1.0
        assert json.loads(r["layout"])["poses"]
    clips = ClipSampler(ds, clip_len=16, stride=15)
    assert len(clips) == 4 * 5  # 76 frames → starts 0, 15, ..., 60
    c = clips[3]
    assert c.frames["side"].shape == (16, *SIZE, 3) and c.actions.shape == (15, 8) and c.state.shape == (16, 8)
    # Action i of a clip leads to frame i + 1: the measured joints at frame i + 1 track it closely.
    assert np.abs(c.state[1:, :7] - c.actions[:, :7]).max() < 0.05
    # Same plan, more episodes: refused (the saved plan differs), with the fix in the message.
    with pytest.raises(ValueError, match="use a new --out folder"):
        generate(
            GenerateConfig(tasks=("pick_place_red",), episodes=6, out=tmp_path / "ds", workers=1, image_size=SIZE),
            progress=False,
        )


def test_task_agnostic_generation(tmp_path):
    cfg = GenerateConfig(tasks=(), episodes=2, out=tmp_path / "play", workers=1, image_size=SIZE, task_agnostic=True)
    generate(cfg, progress=False)
    ds = LeRobotV3Dataset(tmp_path / "play")
    assert len(ds) == 2 and all(r["failure_mode"] == "random_motion" for r in ds.episodes)
    assert len({r["scene_task"] for r in ds.episodes}) == 2


def test_interrupted_generation_keeps_complete_episodes_and_resumes(tmp_path):
    out = tmp_path / "ds"
    cmd = [
        sys.executable,
        "-m",
        "echoarena",
        "twin",
        "generate",
        "--task",
        "push_blue_target",
        "--episodes",
        "6",
        "--out",
        str(out),
        "--workers",
        "2",
        "--image-size",
        "32x48",
        "--quiet",
    ]
    env = dict(os.environ, MUJOCO_GL="egl")
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
    deadline = time.time() + 240
    while time.time() < deadline:
        files = list((out / "meta/episodes").glob("*/*.parquet")) if out.exists() else []
        if len(files) >= 2:
            break
        time.sleep(0.2)
    os.killpg(proc.pid, signal.SIGKILL)  # no chance to clean up
    proc.wait()
    partial = LeRobotV3Dataset(out)
    n = len(partial)
    assert 2 <= n < 6
    for i in range(n):  # every committed episode is complete and decodes
        for cam in partial.cameras:
            assert len(partial.video(i, cam)) == partial.episodes[i]["length"]
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    ds = LeRobotV3Dataset(out)
    assert len(ds) == 6 and sum(r["success"] for r in ds.episodes) == 3
    # The resumed dataset is the one an uninterrupted run makes: same attempts, same order.
    ref = tmp_path / "ref"
    generate(
        GenerateConfig(tasks=("push_blue_target",), episodes=6, out=ref, workers=1, image_size=(32, 48)), progress=False
    )
    ref_ds = LeRobotV3Dataset(ref)
    assert [r["seed"] for r in ds.episodes] == [r["seed"] for r in ref_ds.episodes]
    np.testing.assert_array_equal(ds.arrays(5)["action"], ref_ds.arrays(5)["action"])
    shutil.rmtree(ref)


def test_cli_errors_are_one_line(tmp_path):
    env = dict(os.environ, MUJOCO_GL="egl")
    r = subprocess.run(
        [sys.executable, "-m", "echoarena", "data", "info", str(tmp_path)], capture_output=True, text=True, env=env
    )
    assert r.returncode == 2 and "Traceback" not in r.stderr and "meta/info.json is missing" in r.stderr
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "echoarena",
            "twin",
            "generate",
            "--task",
            "fly",
            "--episodes",
            "1",
            "--out",
            str(tmp_path / "x"),
        ],
        capture_output=True,
        text=True,
        env=env,
    )
    assert r.returncode == 2 and "unknown task 'fly'" in r.stderr and not (tmp_path / "x").exists()
    r = subprocess.run([sys.executable, "-m", "echoarena", "twin", "tasks"], capture_output=True, text=True, env=env)
    names = [line.split("\t")[0] for line in r.stdout.splitlines()]
    assert names[:4] == ["pick_place_red", "stack_green_yellow", "push_blue_target", "both_cubes_plate"]


def _lerobot_python() -> str | None:
    try:
        import lerobot  # noqa: F401

        return sys.executable
    except ImportError:
        pass
    py = os.environ.get("ECHOARENA_LEROBOT_PYTHON")
    return py if py and Path(py).exists() else None


LOAD_WITH_LEROBOT = r"""
import sys, json, numpy as np
try:  # this project's venv keeps LeRobot's torchvision in a folder of its own (scripts/install-lerobot.sh)
    from policies.lerobot_policy import import_lerobot
    import_lerobot()
except ImportError:
    pass
from lerobot.datasets.lerobot_dataset import LeRobotDataset
ds = LeRobotDataset("local/echoarena", root=sys.argv[1], video_backend=sys.argv[2])
out = {"len": len(ds), "episodes": ds.meta.total_episodes}
last = ds[len(ds) - 1]
out["task"] = last["task"]
out["shape"] = list(last["observation.images.side"].shape)
out["pixel_mean"] = float(last["observation.images.side"].mean())
out["state"] = last["observation.state"].tolist()
out["success"] = [bool(v) for v in ds.meta.episodes["success"]]
print(json.dumps(out))
"""


FFMPEG_HINT = (
    "torchcodec (LeRobot's default video backend) needs the system's FFmpeg libraries: on Debian 12 `apt-get install "
    "libavcodec59 libavformat59 libavutil57 libswscale6 libswresample4 libavdevice59 libavfilter8` (.ci/run does)"
)


@pytest.mark.skipif(
    _lerobot_python() is None, reason="lerobot is not installed (set ECHOARENA_LEROBOT_PYTHON to a python that has it)"
)
def test_dataset_loads_in_lerobot(tmp_path):
    """LeRobot itself reads a dataset we wrote, through its default video backend (torchcodec): frames, state, task
    and the success column. Under CI=true a skip here fails the run (tests/conftest.py)."""
    out = tmp_path / "ds"
    generate(
        GenerateConfig(tasks=("stack_green_yellow",), episodes=2, out=out, workers=1, image_size=(32, 48)),
        progress=False,
    )
    r = subprocess.run(
        [_lerobot_python(), "-c", LOAD_WITH_LEROBOT, str(out), "torchcodec"],
        capture_output=True,
        text=True,
        env=dict(os.environ, HF_HUB_OFFLINE="1"),
        timeout=600,
    )
    if "Could not load libtorchcodec" in r.stderr or "No module named 'torchcodec'" in r.stderr:
        pytest.skip(f"LeRobot cannot decode videos here: {FFMPEG_HINT}; torchcodec: {r.stderr.strip()[-300:]}")
    assert r.returncode == 0, r.stderr[-3000:]
    got = json.loads(r.stdout.strip().splitlines()[-1])
    ours = LeRobotV3Dataset(out)
    assert got["len"] == ours.num_frames and got["episodes"] == 2
    assert got["task"] == "stack the green cube on the yellow cube" and got["shape"] == [3, 32, 48]
    last = ours.video(1, "side")[-1]
    assert abs(got["pixel_mean"] - last.mean() / 255.0) < 1e-3
    np.testing.assert_allclose(got["state"], ours.arrays(1)["observation.state"][-1], atol=1e-6)
    assert got["success"] == [bool(r["success"]) for r in ours.episodes]


def test_resume_after_crash_between_commit_and_metadata(tmp_path):
    """A crash after an episode's metadata row but before info.json and the plan state: nothing is run twice."""
    out = tmp_path / "ds"
    cfg = GenerateConfig(tasks=("pick_place_red",), episodes=3, out=out, workers=1, image_size=SIZE)
    generate(cfg, progress=False)
    ds = LeRobotV3Dataset(out)
    last = ds.episodes[-1]
    info = json.loads((out / "meta/info.json").read_text())
    info["total_episodes"] -= 1
    info["total_frames"] -= last["length"]
    (out / "meta/info.json").write_text(json.dumps(info))
    state = json.loads((out / "meta/echoarena_generation.json").read_text())
    state["pick_place_red"]["next_attempt"] = last["attempt"]  # as if the episode had not been recorded
    (out / "meta/echoarena_generation.json").write_text(json.dumps(state))
    (out / "data/chunk-000/.echoarena-tmp-file-003.parquet.x").write_bytes(b"half-written")
    generate(cfg, progress=False)
    ds = LeRobotV3Dataset(out)
    attempts = [r["attempt"] for r in ds.episodes]
    assert len(ds) == 3 and len(set(attempts)) == 3
    assert ds.info["total_frames"] == ds.num_frames and ds.info["total_episodes"] == 3
    assert not list(out.glob("**/.echoarena-tmp-*"))


def test_info_reads_robot_layout_and_lerobot_next_success(tmp_path):
    """`data info` shows the robot, the action/state layout, and a success rate read from LeRobot's per-frame
    ``next.success`` when the episodes' metadata has none (a dataset LeRobot's own writer made)."""
    import pyarrow as pa

    rng = np.random.default_rng(1)
    root = tmp_path / "ds"
    w = _writer(root)
    for _ in range(4):
        e = _episode(rng, 8)
        e.extra.pop("success")
        w.add_episode(e)
    # What LeRobot writes: a per-frame bool feature; episode k succeeds at its last frame when k is odd.
    info = json.loads((root / "meta/info.json").read_text())
    info["features"]["next.success"] = {"dtype": "bool", "shape": [1], "names": None}
    (root / "meta/info.json").write_text(json.dumps(info))
    for f in (root / "data").rglob("*.parquet"):
        t = pq.read_table(f)
        ep, fi = t.column("episode_index").to_numpy(), t.column("frame_index").to_numpy()
        last = np.array([fi[i] == fi[ep == ep[i]].max() for i in range(len(ep))])
        pq.write_table(t.append_column("next.success", pa.array(last & (ep % 2 == 1))), f)
    s = LeRobotV3Dataset(root).summary()
    assert s["robot_type"] == "test" and s["success_from"] == "next.success"
    assert s["success_rate"] == 0.5 and s["success_known"] == 4
    assert s["action"] == {"shape": [3], "names": ["j0", "j1", "j2"]} and s["cameras"] == ["side", "wrist"]
    out = subprocess.run(
        [sys.executable, "-m", "echoarena", "data", "info", str(root)], capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stderr
    shown = json.loads(out.stdout)
    assert shown["robot_type"] == "test" and shown["success_rate"] == 0.5 and shown["success_from"] == "next.success"


def test_train_refuses_another_robot_before_encoding(tmp_path):
    """A dataset recorded on another robot is refused from its metadata, before any frame is encoded."""
    from echoarena.wm.train import TrainConfig, train

    rng = np.random.default_rng(2)
    root = tmp_path / "sawyer"
    w = _writer(root)
    w.add_episode(_episode(rng, 8))
    codec = Path(__import__("echoarena").__file__).parent / "models" / "twin-codec"
    cache = tmp_path / "cache"
    t0 = time.perf_counter()
    with pytest.raises(ValueError, match="was recorded on 'test'; this run trains for 'panda'"):
        train(
            TrainConfig(data=[str(root)], out=str(tmp_path / "run"), vae=str(codec), cache=str(cache)), progress=False
        )
    assert not cache.exists() and time.perf_counter() - t0 < 30


def test_object_metrics_and_weights_are_the_twins_only(tmp_path):
    """The object masks are the twin's colours: on anyone else's frames the codec trains with a plain loss by
    default, refuses an object weight by name, and reports no object IoU (PSNR only)."""
    from echoarena.twin.colours import shows_twin_objects
    from echoarena.wm.vae import TwinVAEConfig, evaluate_vae, train_vae

    rng = np.random.default_rng(3)
    root = tmp_path / "lab"
    w = _writer(root)
    for _ in range(2):
        w.add_episode(_episode(rng, 8))
    assert not shows_twin_objects(root)
    m = train_vae([root], tmp_path / "vae", TwinVAEConfig(steps=2, batch_size=4), progress=False)
    record = json.loads((tmp_path / "vae" / "training.json").read_text())
    assert record["config"]["object_weight"] == 0.0 and m["val_object_iou"] is None and np.isfinite(m["val_psnr_db"])
    with pytest.raises(ValueError, match="--object-weight 20: the object masks are the twin's colours"):
        train_vae([root], tmp_path / "vae2", TwinVAEConfig(steps=2, batch_size=4, object_weight=20), progress=False)
    ev = evaluate_vae(tmp_path / "vae", [root], every=1)
    assert ev["object_iou"] is None and np.isfinite(ev["psnr_db"])


def test_slower_successes_for_a_judges_data_keep_the_default_plan_as_it_was(tmp_path):
    """``--success-speeds``: the experts' speeds drawn from the range given (successes that finish late, as a slow
    policy's do); the default draws exactly what it drew before the option, and a resumed plan must match it."""
    import json as _json

    from echoarena.cli import main
    from echoarena.twin.experts import SPEEDS

    base = GenerateConfig(tasks=("pick_place_red",), episodes=2, out=tmp_path / "a", workers=1, image_size=SIZE)
    assert "success_speeds" not in base.key("pick_place_red") and base.success_speeds == SPEEDS
    slow = GenerateConfig(
        tasks=("pick_place_red",),
        episodes=2,
        out=tmp_path / "b",
        workers=1,
        image_size=SIZE,
        success_speeds=(0.78, 0.85),
    )
    assert slow.key("pick_place_red")["success_speeds"] == [0.78, 0.85]
    generate(slow, progress=False)
    ds = LeRobotV3Dataset(tmp_path / "b")
    speeds = [_json.loads(r["skill"])["speed"] for r in ds.episodes if r["failure_mode"] != "slow"]
    assert speeds and all(0.78 <= v <= 0.85 for v in speeds), speeds
    with pytest.raises(ValueError, match="--success-speeds 1.2,0.6"):
        GenerateConfig(tasks=("pick_place_red",), episodes=1, out=tmp_path / "c", success_speeds=(1.2, 0.6))
    with pytest.raises(SystemExit):
        main(
            [
                "twin",
                "generate",
                "--task",
                "pick_place_red",
                "--episodes",
                "1",
                "--out",
                str(tmp_path / "d"),
                "--success-speeds",
                "slow",
            ]
        )


def test_a_task_that_runs_out_of_attempts_fails_by_name_or_keeps_what_it_has_with_keep_short(tmp_path, capsys):
    """Slow experts never stack both cubes on the plate: its success quota cannot be met in the attempts allowed. By
    default that is an error naming the fix; ``--keep-short`` keeps the failures accepted, goes on to the next task
    and says in the summary what is missing — the same episodes either way, since the plan's key is unchanged."""

    def cfg(out: str, **kw) -> GenerateConfig:
        return GenerateConfig(
            tasks=("both_cubes_plate", "pick_place_red"),
            episodes=2,
            out=tmp_path / out,
            workers=1,
            image_size=SIZE,
            seed=750000,
            success_speeds=(0.75, 0.8),
            max_attempts_factor=1,
            **kw,
        )

    assert cfg("k", keep_short=True).key("both_cubes_plate") == cfg("k").key("both_cubes_plate")
    with pytest.raises(RuntimeError, match="both_cubes_plate.*--keep-short"):
        generate(cfg("strict"), progress=False)
    summary = generate(cfg("kept", keep_short=True), progress=False)
    short = summary["tasks"]["both_cubes_plate"]
    assert (
        short["success"] == 0 and short["failure"] == 1 and short["short_of"] == {"success": 1, "failure": 0, "all": 1}
    )
    assert "pick_place_red" in summary["tasks"]  # the next task ran
    assert "kept (--keep-short)" in capsys.readouterr().err
    ds = LeRobotV3Dataset(tmp_path / "kept")
    assert [r["twin_task"] for r in ds.episodes].count("both_cubes_plate") == 1
    # a judge's card says how the folder was made, with the flags that made it and what it is short of
    from echoarena.judge.card import dataset_origin

    said = dataset_origin(str(tmp_path / "kept"))
    assert (
        "`echoarena twin generate --task both_cubes_plate,pick_place_red --episodes 2 --seed 750000 --image-size "
        "32x48 --success-speeds 0.75,0.8 --keep-short`" in said
    ), said
    assert "short: both_cubes_plate 0 successes + 1 failures" in said
    # the strict run wrote the same accepted episode before it stopped: resuming it with --keep-short finishes it
    again = generate(cfg("strict", keep_short=True), progress=False)
    assert (
        again["tasks"]["both_cubes_plate"]["attempts"] == 2
        and again["episodes_in_dataset"] == summary["episodes_in_dataset"]
    )

"""Episode MCAP logs (Foxglove schemas), recovery after a kill or a cut, the inspect command, and the SQLite index."""

import argparse
import json
import multiprocessing
import os
import subprocess
import sys
import threading
from pathlib import Path

import av
import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory
from PIL import Image

import storage.episode_inspect as inspect_cmd
from storage import EpisodeContent, EpisodeIndex, EpisodeLog, EpisodeReadError, read_episode, recover
from storage.episode_inspect import summary, verify
from storage.episode_log import quaternion_to_rotation, rotation_to_quaternion, step_time_ns

REPO = Path(__file__).resolve().parents[1]
CAMERAS = ["front", "wrist"]
JOINTS = [f"joint{i}" for i in range(7)] + ["gripper"]
LINKS = ["base_link", "forearm"]
T = 15
SIZE = 32
META = {
    "policy": "act",
    "task": "pick_cube",
    "seed": 7,
    "model": "twin-v1",
    "action_interface": "joint_position",
    "env": "echoarena-sim",
    "instruction": "pick up the red cube",
    "note": None,
}
CONFIGS = {"model": {"name": "twin-v1", "steps": [1200, 2300]}, "sampler": {"cfg": 1.5}}
RESULT = {"success": True, "partial_credit": 0.75, "stages": {"reach": 1.0, "grasp": 0.5}, "judge": "vlm"}


def _rotation(rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=4)
    return quaternion_to_rotation(q / np.linalg.norm(q))


def _poses(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    poses = np.tile(np.eye(4), (*shape, 1, 1))
    for idx in np.ndindex(*shape):
        poses[idx][:3, :3] = _rotation(rng)
        poses[idx][:3, 3] = rng.normal(size=3)
    return poses


def _image(cam: int, k: int) -> np.ndarray:
    """Smooth, step-dependent pictures: JPEG keeps them close and no two consecutive frames are equal."""
    y, x = np.mgrid[:SIZE, :SIZE]
    r = (x * 6 + k * 9) % 256
    g = (y * 5 + cam * 60) % 256
    b = ((x + y) * 3 + k * 4) % 256
    return np.stack([r, g, b], axis=-1).astype(np.uint8)


def initial_frames() -> dict[str, np.ndarray]:
    return {cam: _image(i, 0) for i, cam in enumerate(CAMERAS)}


def round_data(r: int, steps: int = T) -> dict:
    """Round ``r`` (0-based) of the test episode, reproducible in a subprocess."""
    rng = np.random.default_rng(100 + r)
    ks = range(r * steps + 1, (r + 1) * steps + 1)
    return {
        "frames": {cam: np.stack([_image(i, k) for k in ks]) for i, cam in enumerate(CAMERAS)},
        "commands": rng.normal(size=(steps, len(JOINTS))),
        "ee_poses": _poses(rng, (steps, 1)),
        "link_poses": {name: _poses(rng, (steps,)) for name in LINKS},
        "timings": {"policy_s": 0.01 * (r + 1), "world_model_s": 1.5},
    }


def make_log(path: Path, image_format: str = "png") -> EpisodeLog:
    return EpisodeLog(path, META, CAMERAS, JOINTS, configs=CONFIGS, image_format=image_format, link_names=LINKS)


def write_episode(path: Path, image_format: str = "png", rounds: int = 3, result: dict | None = RESULT) -> Path:
    with make_log(path, image_format) as log:
        log.write_initial(initial_frames())
        for r in range(rounds):
            log.write_round(**round_data(r))
        log.close(result)
    return path


@pytest.fixture(scope="module")
def episode(tmp_path_factory) -> Path:
    return write_episode(tmp_path_factory.mktemp("ep") / "episode.mcap")


def _expected(rounds: int) -> dict:
    data = [round_data(r) for r in range(rounds)]
    return {
        "commands": np.concatenate([d["commands"] for d in data]),
        "ee_poses": np.concatenate([d["ee_poses"] for d in data]),
        "links": {n: np.concatenate([d["link_poses"][n] for d in data]) for n in LINKS},
        "frames": {c: np.concatenate([d["frames"][c] for d in data]) for c in CAMERAS},
    }


# ---- writing and reading back -------------------------------------------------------------------------------


def test_round_trip(episode):
    content = read_episode(episode, decode=True)
    want = _expected(3)
    assert isinstance(content, EpisodeContent)
    assert content.complete and content.error is None and content.dropped_messages == 0
    assert (content.rounds, content.steps) == (3, 45)
    assert content.cameras == CAMERAS and content.joint_names == JOINTS and content.link_names == LINKS
    np.testing.assert_array_equal(content.commands, want["commands"])
    np.testing.assert_allclose(content.ee_poses, want["ee_poses"], atol=1e-6)
    for name in LINKS:
        np.testing.assert_allclose(content.link_poses[name], want["links"][name], atol=1e-6)
    for cam in CAMERAS:
        np.testing.assert_array_equal(np.stack(content.frames[cam]), want["frames"][cam])  # PNG is lossless
        np.testing.assert_array_equal(content.initial_frames[cam], initial_frames()[cam])
    assert content.meta == {k: "" if v is None else str(v) for k, v in META.items()}
    configs = {n: json.loads(b) for n, b in content.attachments.items()}
    assert configs == {f"config/{k}.json": v for k, v in CONFIGS.items()}
    assert content.result == {
        "success": "true",
        "partial_credit": "0.75",
        "stages.reach": "1.0",
        "stages.grasp": "0.5",
        "judge": "vlm",
    }
    assert [m["steps"] for m in content.round_markers] == [15, 30, 45]
    assert content.timings[1] == {"policy_s": 0.02, "world_model_s": 1.5}


def test_summary_and_verify_of_a_finished_file(episode):
    info = summary(episode)
    assert info["complete"] and (info["rounds"], info["steps"]) == (3, 45)
    topics = {t: (v["schema"], v["messages"]) for t, v in info["topics"].items()}
    assert topics == {
        "/camera/front": ("foxglove.CompressedImage", 46),
        "/camera/wrist": ("foxglove.CompressedImage", 46),
        "/joints/command": ("foxglove.JointStates", 45),
        "/tf": ("foxglove.FrameTransforms", 45),
        "/episode/round": ("echoarena.RoundMarker", 3),
    }
    assert info["duration_s"] == pytest.approx(4.5)
    assert info["episode"]["policy"] == "act" and info["result"]["success"] == "true"
    assert set(info["attachments"]) == {"config/model.json", "config/sampler.json"}
    assert verify(episode) == []


def test_jpeg_frames_are_close(tmp_path):
    content = read_episode(write_episode(tmp_path / "jpeg.mcap", image_format="jpeg", rounds=1), decode=True)
    want = round_data(0)["frames"]
    for cam in CAMERAS:
        got = np.stack(content.frames[cam]).astype(float)
        assert np.abs(got - want[cam]).mean() < 4.0
    assert verify(tmp_path / "jpeg.mcap") == []


def test_generic_mcap_reader_sees_foxglove_schemas(episode):
    with open(episode, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == ""
        schemas = {s.name: s.encoding for s in reader.get_summary().schemas.values()}
        assert schemas["foxglove.CompressedImage"] == "protobuf"
        assert schemas["foxglove.JointStates"] == "protobuf"
        assert schemas["foxglove.FrameTransforms"] == "protobuf"
        assert schemas["echoarena.RoundMarker"] == "jsonschema"
        assert sum(1 for _ in reader.iter_messages()) == 46 * 2 + 45 * 2 + 3
        decoded = {}
        topics = ["/joints/command", "/tf", "/camera/front"]
        for _, channel, message, proto in reader.iter_decoded_messages(topics=topics):
            decoded.setdefault(channel.topic, (message, proto))
    start = int(read_episode(episode).start_ns)
    msg, joints = decoded["/joints/command"]
    assert msg.log_time == step_time_ns(start, 1, 10.0) == start + 100_000_000
    assert [j.name for j in joints.joints] == JOINTS
    np.testing.assert_array_equal([j.position for j in joints.joints], round_data(0)["commands"][0])
    _, tf = decoded["/tf"]
    assert [(t.parent_frame_id, t.child_frame_id) for t in tf.transforms] == [
        ("world", "ee_0"),
        ("world", "base_link"),
        ("world", "forearm"),
    ]
    msg, image = decoded["/camera/front"]
    assert (msg.log_time, image.frame_id, image.format) == (start, "front", "png")


def test_quaternion_conversion_is_robust():
    rng = np.random.default_rng(0)
    rotations = [_rotation(rng) for _ in range(300)]
    rotations += [np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0]), np.diag([-1.0, -1.0, 1.0]), np.eye(3)]
    for rot in rotations:
        q = rotation_to_quaternion(rot)
        assert q[3] >= 0 and np.linalg.norm(q) == pytest.approx(1.0)
        np.testing.assert_allclose(quaternion_to_rotation(q), rot, atol=1e-12)
    np.testing.assert_allclose(rotation_to_quaternion(np.diag([1.0, -1.0, -1.0])), [1, 0, 0, 0], atol=1e-12)


def _bad_rounds() -> list[tuple[str, dict]]:
    cases = []
    d = round_data(0)
    cases.append(("frames", {**d, "frames": {**d["frames"], "side": d["frames"]["front"]}}))  # undeclared camera
    cases.append(("missing camera", {**d, "frames": {"front": d["frames"]["front"]}}))
    cases.append(("uint8", {**d, "frames": {c: f.astype(np.float32) for c, f in d["frames"].items()}}))
    cases.append(("like commands", {**d, "frames": {c: f[:-1] for c, f in d["frames"].items()}}))  # T mismatch
    cases.append(("commands", {**d, "commands": d["commands"][:, :3]}))
    cases.append(("NaN", {**d, "commands": np.where(np.eye(T, 8, dtype=bool), np.nan, d["commands"])}))
    nan_pose = d["ee_poses"].copy()
    nan_pose[3, 0, 0, 3] = np.nan
    cases.append(("ee_poses contains NaN", {**d, "ee_poses": nan_pose}))
    cases.append(("ee_poses", {**d, "ee_poses": d["ee_poses"][:, 0]}))
    cases.append(("link_poses", {**d, "link_poses": {**d["link_poses"], "elbow": d["link_poses"]["forearm"]}}))
    cases.append(("homogeneous", {**d, "ee_poses": np.swapaxes(d["ee_poses"], -1, -2)}))
    cases.append(("timings", {**d, "timings": {"x": float("nan")}}))
    return cases


def test_input_validation_names_the_argument(tmp_path):
    log = make_log(tmp_path / "v.mcap")
    for needle, kwargs in _bad_rounds():
        with pytest.raises(ValueError, match=needle):
            log.write_round(**kwargs)
    assert (log.rounds, log.steps) == (0, 0)  # nothing of a rejected round was written
    with pytest.raises(ValueError, match="not declared"):
        log.write_initial({**initial_frames(), "side": initial_frames()["front"]})
    log.write_round(**round_data(0))
    small = {c: f[:, :16] for c, f in round_data(1)["frames"].items()}
    with pytest.raises(ValueError, match="logged 32×32"):
        log.write_round(**{**round_data(1), "frames": small})
    log.close()
    log.close()  # idempotent
    with pytest.raises(RuntimeError, match="closed"):
        log.write_round(**round_data(1))
    assert verify(tmp_path / "v.mcap") == []
    for bad in [dict(image_format="webp"), dict(fps=0), dict(cameras=["a/b"]), dict(joint_names=[])]:
        args = dict(path=tmp_path / "w.mcap", meta=META, cameras=CAMERAS, joint_names=JOINTS) | bad
        with pytest.raises(ValueError, match=next(iter(bad))):
            EpisodeLog(**args)
    with pytest.raises(ValueError, match="meta"):
        EpisodeLog(tmp_path / "m.mcap", {"seed": [1]}, CAMERAS, JOINTS)


def test_refuses_to_overwrite_existing_logs(tmp_path, episode):
    before = episode.read_bytes()
    with pytest.raises(FileExistsError, match="finished"):
        make_log(episode)
    assert episode.read_bytes() == before
    partial = tmp_path / "partial.mcap"
    partial.write_bytes(before[: len(before) // 2])
    with pytest.raises(FileExistsError, match="recover"):
        make_log(partial)


def test_exception_inside_with_block_still_finishes_the_file(tmp_path):
    path = tmp_path / "aborted.mcap"
    with pytest.raises(RuntimeError, match="world model died"):
        with make_log(path) as log:
            log.write_round(**round_data(0))
            raise RuntimeError("world model died")
    content = read_episode(path)
    assert content.complete and content.rounds == 1 and content.result is None
    assert "world model died" in content.metadata["aborted"]["error"]


# ---- kills and cuts -----------------------------------------------------------------------------------------

KILL_SCRIPT = """
import os, signal, sys
sys.path[:0] = [{repo!r}, {tests!r}]
from test_storage import make_log, initial_frames, round_data
from storage.episode_log import encode_image
log = make_log(sys.argv[1])
log.write_initial(initial_frames())
log.write_round(**round_data(0))
log.write_round(**round_data(1))
d = round_data(2)
for t in range(6):  # half of round 3 reaches the disk, then the process dies before the marker
    images = {{cam: encode_image(d["frames"][cam][t], "png") for cam in d["frames"]}}
    links = {{n: p[t] for n, p in d["link_poses"].items()}}
    log._write_step(31 + t, images, d["commands"][t], d["ee_poses"][t], links)
log._sync()
os.kill(os.getpid(), signal.SIGKILL)
"""


def test_process_killed_mid_round_recovers_whole_rounds(tmp_path):
    path, out = tmp_path / "killed.mcap", tmp_path / "recovered.mcap"
    script = KILL_SCRIPT.format(repo=str(REPO), tests=str(REPO / "tests"))
    proc = subprocess.run([sys.executable, "-c", script, str(path)], capture_output=True, text=True, timeout=60)
    assert proc.returncode == -9, proc.stderr
    info = summary(path)
    assert not info["complete"] and info["unfinished_round_messages"] == 6 * 4  # 2 images, joints, tf per step
    assert any("not finished" in p for p in verify(path))
    content = recover(path, out)
    assert (content.rounds, content.steps) == (2, 30)
    assert verify(out) == []
    back = read_episode(out, decode=True)
    want = _expected(2)
    np.testing.assert_array_equal(back.commands, want["commands"])
    np.testing.assert_allclose(back.ee_poses, want["ee_poses"], atol=1e-6)
    np.testing.assert_array_equal(np.stack(back.frames["wrist"]), want["frames"]["wrist"])
    assert back.metadata["recovered"] == {"from": str(path), "rounds": "2"}
    assert back.meta["policy"] == "act" and back.attachments == content.attachments
    assert back.start_ns == content.start_ns and len(back.initial_frames) == 2
    with pytest.raises(FileExistsError):
        recover(path, out)


def test_truncated_at_any_offset_never_yields_a_partial_round(tmp_path, episode):
    data = episode.read_bytes()
    full = read_episode(episode)
    header_end = data.index(b"config/sampler.json") + 200  # past the metadata and config attachments
    cuts = np.linspace(header_end, len(data) - 1, 14).astype(int).tolist() + [len(data) - 40]
    seen = set()
    for i, cut in enumerate(cuts):
        src, out = tmp_path / f"cut{i}.mcap", tmp_path / f"rec{i}.mcap"
        src.write_bytes(data[:cut])
        content = recover(src, out)
        assert content.steps == T * content.rounds
        np.testing.assert_array_equal(content.commands, full.commands[: content.steps])
        assert read_episode(out).rounds == content.rounds
        if i % 4 == 0:
            assert verify(out) == []
        seen.add(content.rounds)
    assert seen == {0, 1, 2, 3}
    (tmp_path / "stub.mcap").write_bytes(data[:30])
    with pytest.raises(EpisodeReadError, match="not an EchoArena episode log"):
        read_episode(tmp_path / "stub.mcap")


def test_verify_reports_corruption_and_truncation(tmp_path, episode):
    data = bytearray(episode.read_bytes())
    for frac in (0.3, 0.5, 0.8):
        off = int(len(data) * frac)
        bad = bytearray(data)
        bad[off : off + 4] = bytes(255 - b for b in bad[off : off + 4])
        (tmp_path / "bad.mcap").write_bytes(bad)
        problems = verify(tmp_path / "bad.mcap")
        assert any(p.startswith("unreadable") for p in problems), problems  # chunk CRC or zstd catches it
    (tmp_path / "short.mcap").write_bytes(data[: len(data) // 2])
    problems = verify(tmp_path / "short.mcap")
    assert any("not finished" in p for p in problems) and any("truncated" in p for p in problems)


# ---- inspect command ----------------------------------------------------------------------------------------


def _inspect(*argv: str) -> int:
    parser = argparse.ArgumentParser()
    inspect_cmd.add_arguments(parser)
    return inspect_cmd.run(parser.parse_args([str(a) for a in argv]))


def test_inspect_summary_and_json(episode, capsys):
    assert _inspect(episode) == 0
    out = capsys.readouterr().out
    assert "finished" in out and "rounds 3, steps 45" in out and "verify: OK" in out
    assert _inspect(episode, "--json") == 0
    info = json.loads(capsys.readouterr().out)
    assert info["steps"] == 45 and info["problems"] == []


def test_inspect_export_mp4_gif_and_frames(tmp_path, episode):
    assert _inspect(episode, "--export", tmp_path / "mp4", "--frames") == 0
    with av.open(str(tmp_path / "mp4" / "front.mp4")) as c:
        frames = [f.to_ndarray(format="rgb24") for f in c.decode(video=0)]
    assert len(frames) == 46 and frames[0].shape == (SIZE, SIZE, 3)
    pngs = sorted((tmp_path / "mp4" / "wrist").glob("*.png"))
    assert [p.name for p in pngs[:2]] == ["00000.png", "00001.png"] and len(pngs) == 46
    np.testing.assert_array_equal(np.asarray(Image.open(pngs[5])), round_data(0)["frames"]["wrist"][4])
    assert _inspect(episode, "--export", tmp_path / "gif", "--format", "gif") == 0
    with Image.open(tmp_path / "gif" / "wrist.gif") as gif:
        assert gif.n_frames == 46


def test_inspect_exports_odd_sizes(tmp_path):
    path = tmp_path / "odd.mcap"
    with EpisodeLog(path, META, ["cam"], JOINTS) as log:
        d = round_data(0)
        log.write_round({"cam": d["frames"]["front"][:, :31, :27]}, d["commands"], d["ee_poses"])
    assert _inspect(path, "--export", tmp_path / "out") == 0
    with av.open(str(tmp_path / "out" / "cam.mp4")) as c:
        frames = [f.to_ndarray(format="rgb24") for f in c.decode(video=0)]
    assert len(frames) == T and frames[0].shape == (32, 28, 3)


def test_inspect_recover_and_exit_codes(tmp_path, episode, capsys):
    short = tmp_path / "short.mcap"
    short.write_bytes(episode.read_bytes()[: int(episode.stat().st_size * 0.8)])
    assert _inspect(short) == 1
    assert "NOT FINISHED" in capsys.readouterr().out
    assert _inspect(short, "--recover", tmp_path / "fixed.mcap") == 0
    assert "recovered 2 rounds, 30 steps" in capsys.readouterr().out
    (tmp_path / "notes.txt").write_text("hello, not an mcap\n")
    bad_inputs = [
        [tmp_path / "missing.mcap"],
        [tmp_path / "notes.txt"],
        [short, "--recover", tmp_path / "fixed.mcap"],  # output exists
        [episode, "--export", tmp_path / "mp4_twice"],
        [episode, "--frames"],
    ]
    assert _inspect(episode, "--export", tmp_path / "mp4_twice") == 0
    capsys.readouterr()
    for argv in bad_inputs:
        assert _inspect(*argv) == 2, argv
        err = capsys.readouterr().err.strip()
        assert err.startswith("echoarena inspect: error:") and "\n" not in err, err
    proc = subprocess.run(
        [sys.executable, "-m", "storage.episode_inspect", str(tmp_path / "notes.txt")],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2 and "not an MCAP file" in proc.stderr and "Traceback" not in proc.stderr


# ---- SQLite index -------------------------------------------------------------------------------------------


def _index_worker(db: str, owner: str, n: int, barrier=None) -> None:
    """Opens the index and adds and finishes ``n`` episodes; runs in threads and in spawned processes."""
    if barrier is not None:
        barrier.wait(timeout=60)
    index = EpisodeIndex(db)
    for i in range(n):
        episode_id = index.add_episode(owner=owner, policy="act", task="pick", seed=i, path=f"/runs/{owner}/{i}.mcap")
        result = {"success": i % 2 == 0, "judge": {"score": i}, "partial_credit": 0.5}
        index.update_episode(episode_id, status="finished", steps=45, rounds=3, **result)


def _index_process(db: str, owner: str, n: int, barrier, err: str) -> None:
    """A spawned writer that leaves its traceback behind, so a failure says why instead of 'exit code 1'."""
    import traceback

    try:
        _index_worker(db, owner, n, barrier)
    except BaseException:
        Path(err).write_text(traceback.format_exc())
        raise


def test_index_concurrent_writers(tmp_path):
    """10 writers start together on a database none of them has created yet: no "database is locked"."""
    db = str(tmp_path / "index.sqlite")
    errors: list[BaseException] = []
    ctx = multiprocessing.get_context("spawn")
    barrier = ctx.Barrier(10)  # works across threads and processes alike

    def guarded(owner: str) -> None:
        try:
            _index_worker(db, owner, 25, barrier)
        except BaseException as e:  # surfaced below, e.g. "database is locked"
            errors.append(e)

    errs = [str(tmp_path / f"proc{i}.err") for i in range(2)]
    procs = [ctx.Process(target=_index_process, args=(db, f"proc{i}", 25, barrier, errs[i])) for i in range(2)]
    threads = [threading.Thread(target=guarded, args=(f"thread{i}",)) for i in range(8)]
    for worker in procs + threads:
        worker.start()
    for worker in threads + procs:
        worker.join(timeout=120)
    assert not errors, errors
    assert [p.exitcode for p in procs] == [0, 0], [Path(e).read_text() for e in errs if Path(e).exists()]
    index = EpisodeIndex(db)
    rows = index.list()
    assert len(rows) == 250 and len({r["id"] for r in rows}) == 250
    assert all(r["status"] == "finished" and r["steps"] == 45 and r["finished"] for r in rows)
    assert len(index.list(owner="proc1")) == 25 and len(index.list(owner="thread3", success=True)) == 13
    assert index.schema_version == 1
    procs_span = [r["created"] for r in rows if r["owner"].startswith("proc")]
    threads_span = [r["created"] for r in rows if r["owner"].startswith("thread")]
    assert min(procs_span) < max(threads_span) and min(threads_span) < max(procs_span)  # they did overlap


def test_index_owner_isolation_filters_and_labels(tmp_path):
    index = EpisodeIndex(tmp_path / "index.sqlite")
    a = index.add_episode(owner="alice", policy="act", task="pick", seed=1, extra={"gpu": "h100"})
    b = index.add_episode(owner="bob", policy="dp", task="pick", seed=2)
    assert index.get(a)["owner"] == "alice" and index.get(a, owner="alice")["extra"] == {"gpu": "h100"}
    assert index.get(a, owner="bob") is None and index.get("nope") is None
    assert [r["id"] for r in index.list(owner="bob")] == [b]
    assert [r["id"] for r in index.list(task="pick")] == [a, b]
    assert [r["id"] for r in index.list(policy="act", owner="bob")] == []
    index.update_episode(a, status="failed", failure="world model OOM")
    row = index.get(a)
    assert row["status"] == "failed" and row["failure"] == "world model OOM" and row["finished"] is not None
    assert row["success"] is None and row["judge"] is None
    with pytest.raises(ValueError, match="bogus"):
        index.update_episode(a, bogus=1)
    with pytest.raises(ValueError, match="owner"):
        index.update_episode(a, owner="mallory")
    with pytest.raises(ValueError, match="status"):
        index.update_episode(a, status="exploded")
    with pytest.raises(KeyError):
        index.update_episode("nope", steps=1)
    with pytest.raises(ValueError, match="unknown filter"):
        index.list(colour="red")
    index.add_label(b, "carol", success=True, stage=0.5, note="clean grasp")
    index.add_label(b, "dave", success=False)
    assert [(lab["annotator"], lab["success"]) for lab in index.labels(b)] == [("carol", True), ("dave", False)]
    with pytest.raises(KeyError):
        index.add_label("nope", "carol", success=True)
    twin = index.add_episode(owner="bob", policy="dp", task="pick", seed=3, env="twin")
    with pytest.raises(ValueError, match="twin episode.*ground truth"):
        index.add_label(twin, "carol", success=True)
    assert index.labels(twin) == []


def test_index_api_keys(tmp_path):
    db = tmp_path / "index.sqlite"
    index = EpisodeIndex(db)
    key = index.create_key("alice")
    other = index.create_key("bob")
    assert key.startswith("ea_") and len(key) > 30 and key != other
    assert index.check_key(key) == "alice" and index.check_key(other) == "bob"
    assert index.check_key("ea_wrong") is None and index.check_key("") is None
    assert index.revoke_key(key) and not index.revoke_key(key)
    assert index.check_key(key) is None and index.check_key(other) == "bob"
    stored = b"".join(p.read_bytes() for p in tmp_path.iterdir() if p.name.startswith("index.sqlite"))
    assert key.encode() not in stored and other.encode() not in stored
    assert EpisodeIndex(db).check_key(other) == "bob"  # survives reopening


def test_package_exports():
    import storage

    assert set(storage.__all__) >= {"EpisodeLog", "EpisodeContent", "read_episode", "recover", "EpisodeIndex"}
    assert os.path.basename(storage.episode_inspect.__file__) == "episode_inspect.py"

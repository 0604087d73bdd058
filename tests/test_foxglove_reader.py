"""Episode MCAP logs open in the reader Foxglove itself uses (@mcap/core + protobufjs, run under Node.js).

``tests/foxglove/read_mcap.mjs`` reads a file with @mcap/core's ``McapIndexedReader`` (and a second pass with
``McapStreamReader``), decodes every protobuf message from the FileDescriptorSet in its schema record the way
Foxglove does (protobufjs ``Root.fromDescriptor``) and every JSON message with ``JSON.parse``, and prints what it
found as JSON. These tests write real episodes with ``EpisodeLog`` and compare that output with what Python wrote.
"""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from storage import EpisodeLog, recover
from storage.episode_log import quaternion_to_rotation, rotation_to_quaternion, step_time_ns

NODE_DIR = Path(__file__).resolve().parent / "foxglove"
SCRIPT = NODE_DIR / "read_mcap.mjs"
CAMERAS = ["side", "wrist"]
JOINTS = [f"joint{i}" for i in range(7)] + ["gripper"]
LINKS = ["l0", "l1"]
META = {"policy": "p", "task": "t", "seed": 0, "model": "twin-v1"}
CONFIGS = {"model": {"name": "twin-v1", "steps": [10, 20]}, "sampler": {"cfg": 1.5}}
RESULT = {"success": True, "partial_credit": 0.5}
SIZE, T, ROUNDS, FPS = 32, 15, 2, 10.0
START_NS = 1_700_000_000_123_456_789
NPM_TIMEOUT_S = 300
NODE_TIMEOUT_S = 60
SCHEMAS = {
    "foxglove.CompressedImage": "protobuf",
    "foxglove.JointStates": "protobuf",
    "foxglove.FrameTransforms": "protobuf",
    "echoarena.RoundMarker": "jsonschema",
}
CHANNELS = {
    **{f"/camera/{cam}": ("protobuf", "foxglove.CompressedImage") for cam in CAMERAS},
    "/joints/command": ("protobuf", "foxglove.JointStates"),
    "/tf": ("protobuf", "foxglove.FrameTransforms"),
    "/episode/round": ("json", "echoarena.RoundMarker"),
}
MAGIC = {"jpeg": "jpeg", "png": "png"}


# ---- the Node.js side ---------------------------------------------------------------------------------------


def _needs_install() -> bool:
    """npm ci only when node_modules is missing or older than the lock file (npm writes its own copy there)."""
    installed = NODE_DIR / "node_modules" / ".package-lock.json"
    return not installed.exists() or installed.stat().st_mtime < (NODE_DIR / "package-lock.json").stat().st_mtime


@pytest.fixture(scope="module")
def node() -> str:
    node_bin, npm_bin = shutil.which("node"), shutil.which("npm")
    if node_bin is None or npm_bin is None:
        pytest.skip("node and npm must be on PATH to run the Foxglove (@mcap/core) reader")
    if _needs_install():
        cmd = [npm_bin, "ci", "--silent", "--no-audit", "--no-fund"]
        try:
            proc = subprocess.run(cmd, cwd=NODE_DIR, capture_output=True, text=True, timeout=NPM_TIMEOUT_S)
        except subprocess.TimeoutExpired as e:
            pytest.fail(f"`{' '.join(cmd)}` in {NODE_DIR} timed out after {NPM_TIMEOUT_S}s:\n{e.stdout}\n{e.stderr}")
        if proc.returncode != 0:
            pytest.fail(f"`{' '.join(cmd)}` in {NODE_DIR} failed ({proc.returncode}):\n{proc.stdout}\n{proc.stderr}")
    return node_bin


def run_reader(node: str, path: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [node, str(SCRIPT), str(path)], cwd=NODE_DIR, capture_output=True, text=True, timeout=NODE_TIMEOUT_S
    )


def read_with_foxglove(node: str, path: Path) -> dict:
    proc = run_reader(node, path)
    if proc.returncode != 0:
        pytest.fail(f"the Foxglove reader rejected {path.name} ({proc.returncode}):\n{proc.stderr}")
    return json.loads(proc.stdout)


# ---- the episode ----------------------------------------------------------------------------------------------


def _image(cam: int, k: int) -> np.ndarray:
    y, x = np.mgrid[:SIZE, :SIZE]
    rgb = [(x * 6 + k * 9) % 256, (y * 5 + cam * 60) % 256, ((x + y) * 3 + k * 4) % 256]
    return np.stack(rgb, axis=-1).astype(np.uint8)


def _poses(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    poses = np.tile(np.eye(4), (*shape, 1, 1))
    for idx in np.ndindex(*shape):
        q = rng.normal(size=4)
        poses[idx][:3, :3] = quaternion_to_rotation(q / np.linalg.norm(q))
        poses[idx][:3, 3] = rng.normal(size=3)
    return poses


def _round(r: int) -> dict:
    rng = np.random.default_rng(7 + r)
    ks = range(r * T + 1, (r + 1) * T + 1)
    return {
        "frames": {cam: np.stack([_image(i, k) for k in ks]) for i, cam in enumerate(CAMERAS)},
        "commands": rng.normal(size=(T, len(JOINTS))),
        "ee_poses": _poses(rng, (T, 1)),
        "link_poses": {name: _poses(rng, (T,)) for name in LINKS},
        "timings": {"policy_s": 0.01 * (r + 1)},
    }


ROUND_DATA = [_round(r) for r in range(ROUNDS)]
COMMANDS = np.concatenate([d["commands"] for d in ROUND_DATA])  # [30, 8]
EE_POSES = np.concatenate([d["ee_poses"] for d in ROUND_DATA])  # [30, 1, 4, 4]
LINK_POSES = {n: np.concatenate([d["link_poses"][n] for d in ROUND_DATA]) for n in LINKS}  # [30, 4, 4] each


def write_episode(path: Path, image_format: str) -> Path:
    with EpisodeLog(
        path,
        META,
        cameras=CAMERAS,
        joint_names=JOINTS,
        configs=CONFIGS,
        image_format=image_format,
        fps=FPS,
        link_names=LINKS,
        start_ns=START_NS,
    ) as log:
        log.write_initial({cam: _image(i, 0) for i, cam in enumerate(CAMERAS)})
        for data in ROUND_DATA:
            log.write_round(**data)
        log.close(RESULT)
    return path


@pytest.fixture(scope="module")
def episodes(tmp_path_factory) -> dict[str, Path]:
    tmp = tmp_path_factory.mktemp("foxglove")
    return {fmt: write_episode(tmp / f"episode_{fmt}.mcap", fmt) for fmt in ("jpeg", "png")}


# ---- checks ---------------------------------------------------------------------------------------------------


def _expected_transforms(steps: int) -> list[list[tuple[str, np.ndarray]]]:
    """Per step: (child frame, pose) in the order EpisodeLog writes them (arms first, then links)."""
    return [
        [(f"ee_{a}", EE_POSES[k, a]) for a in range(EE_POSES.shape[1])] + [(n, LINK_POSES[n][k]) for n in LINKS]
        for k in range(steps)
    ]


def check_episode(out: dict, image_format: str, steps: int) -> None:
    """Everything the Foxglove reader reported about an episode of ``steps`` steps (whole rounds) of our data."""
    rounds = steps // T
    assert out["summaryOk"] is True
    assert out["header"]["profile"] == ""
    assert out["header"]["library"].startswith("echoarena-storage/1; mcap-python/")
    assert out["summary"]["chunkCompression"] == ["zstd"]
    assert out["summary"]["chunkTimesMonotonic"] is True
    assert out["stream"]["done"] is True and out["stream"]["dataSectionCrcOk"] is True

    assert {s["name"]: s["encoding"] for s in out["schemas"]} == SCHEMAS
    assert len(out["schemas"]) == len(SCHEMAS)
    assert {c["topic"]: (c["messageEncoding"], c["schemaName"]) for c in out["channels"]} == CHANNELS
    counts = {
        **{f"/camera/{cam}": 1 + steps for cam in CAMERAS},
        "/joints/command": steps,
        "/tf": steps,
        "/episode/round": rounds,
    }
    assert out["counts"] == counts
    stats = out["summary"]["statistics"]
    assert stats["channelMessageCounts"] == {k: str(v) for k, v in counts.items()}
    assert stats["messageCount"] == str(sum(counts.values())) and out["stream"]["messages"] == sum(counts.values())

    times = [str(step_time_ns(START_NS, k, FPS)) for k in range(1, steps + 1)]
    order = out["order"]
    assert order["logTimeMonotonic"] and order["publishEqualsLog"] and order["headerStampEqualsLog"]
    assert (order["first"], order["last"]) == (str(START_NS), times[-1])
    assert (stats["messageStartTime"], stats["messageEndTime"]) == (str(START_NS), times[-1])

    for cam in CAMERAS:
        img = out["images"][f"/camera/{cam}"]
        assert img["count"] == 1 + steps
        assert img["formats"] == [image_format]
        assert img["magic"] == [MAGIC[image_format]]
        assert img["frameIds"] == [cam]

    joints = out["joints"]
    assert joints["count"] == steps and joints["names"] == JOINTS
    assert sorted(joints["fields"]) == ["name", "position"]  # velocity/effort are proto3 optional: absent, not 0
    assert joints["first"]["names"] == JOINTS and joints["last"]["names"] == JOINTS
    np.testing.assert_allclose(joints["first"]["positions"], COMMANDS[0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(joints["last"]["positions"], COMMANDS[steps - 1], rtol=0, atol=1e-12)
    np.testing.assert_allclose(joints["positions"], COMMANDS[:steps], rtol=0, atol=1e-12)
    assert joints["timesNs"] == times

    tf = out["tf"]
    assert tf["count"] == steps and tf["parentFrames"] == ["world"]
    assert tf["childFrames"] == ["ee_0", *LINKS]
    for k, (got, want) in enumerate(zip(tf["messages"], _expected_transforms(steps), strict=True)):
        assert [t["child"] for t in got] == [child for child, _ in want]
        assert all(t["parent"] == "world" and t["timeNs"] == times[k] for t in got)
        np.testing.assert_allclose([t["translation"] for t in got], [p[:3, 3] for _, p in want], atol=1e-12)
        quats = [rotation_to_quaternion(p[:3, :3]) for _, p in want]
        np.testing.assert_allclose([t["rotation"] for t in got], quats, atol=1e-12)
    first = tf["first"][0]
    assert (first["parent"], first["child"]) == ("world", "ee_0")
    np.testing.assert_allclose(first["translation"], EE_POSES[0, 0, :3, 3], atol=1e-12)
    np.testing.assert_allclose(first["rotation"], rotation_to_quaternion(EE_POSES[0, 0, :3, :3]), atol=1e-12)

    assert [(m["round"], m["steps"]) for m in out["rounds"]] == [(r + 1, (r + 1) * T) for r in range(rounds)]
    assert [m["logTimeNs"] for m in out["rounds"]] == [times[(r + 1) * T - 1] for r in range(rounds)]
    assert [m["timings"] for m in out["rounds"]] == [d["timings"] for d in ROUND_DATA[:rounds]]

    episode = out["metadata"]["episode"]
    assert (episode["policy"], episode["task"], episode["seed"]) == ("p", "t", "0")
    assert episode == {k: str(v) for k, v in META.items()}
    log_meta = out["metadata"]["echoarena.log"]
    assert log_meta["image_format"] == image_format and json.loads(log_meta["joint_names"]) == JOINTS
    assert log_meta["start_ns"] == str(START_NS)
    attachments = {a["name"]: a["mediaType"] for a in out["attachments"]}
    assert attachments == {f"config/{name}.json": "application/json" for name in CONFIGS}
    assert sorted(out["summary"]["attachmentIndexes"]) == sorted(attachments)


# ---- tests ----------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("image_format", ["jpeg", "png"])
def test_foxglove_reader_opens_episode(node, episodes, image_format):
    out = read_with_foxglove(node, episodes[image_format])
    check_episode(out, image_format, steps=ROUNDS * T)
    assert out["metadata"]["result"] == {"success": "true", "partial_credit": "0.5"}
    assert set(out["metadata"]) == {"episode", "echoarena.log", "result"}


def test_foxglove_reader_opens_recovered_log(node, episodes, tmp_path):
    data = episodes["jpeg"].read_bytes()
    cut, fixed = tmp_path / "cut.mcap", tmp_path / "recovered.mcap"
    cut.write_bytes(data[: int(len(data) * 0.7)])
    rejected = run_reader(node, cut)  # no footer, no summary: the indexed reader must refuse it, not misread it
    assert rejected.returncode != 0 and "read_mcap:" in rejected.stderr

    content = recover(cut, fixed)
    assert content.rounds >= 1 and content.steps == content.rounds * T  # 70% is past round 1's fsync
    out = read_with_foxglove(node, fixed)
    check_episode(out, "jpeg", steps=content.steps)
    assert out["metadata"]["recovered"] == {"from": str(cut), "rounds": str(content.rounds)}
    assert "result" not in out["metadata"]  # the result record is written at close, past the cut

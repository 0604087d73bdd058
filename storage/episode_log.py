"""One MCAP file per episode, in Foxglove schemas, flushed and fsynced after every round.

A world-model episode runs for minutes on a GPU; a crash or a kill must not cost the rounds already run. So the
log is written in place (no temp file), each round ends with a marker message and a chunk flush plus ``fsync``,
and ``storage.recover`` can rebuild a finished file from whatever complete rounds reached the disk.
"""

from __future__ import annotations

import io
import json
import math
import os
import re
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any, BinaryIO

import numpy as np
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.JointState_pb2 import JointState
from foxglove_schemas_protobuf.JointStates_pb2 import JointStates
from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
from foxglove_schemas_protobuf.Vector3_pb2 import Vector3
from google.protobuf.timestamp_pb2 import Timestamp
from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, Writer
from mcap_protobuf.schema import register_schema
from PIL import Image

from storage.rotations import matrix_to_quat, quat_to_matrix

FORMAT_VERSION = "1"
LOG_METADATA = "echoarena.log"  # our own header record: what a reader needs to rebuild arrays
EPISODE_METADATA = "episode"
RESULT_METADATA = "result"
ABORTED_METADATA = "aborted"
CAMERA_TOPIC = "/camera/"
JOINTS_TOPIC = "/joints/command"
TF_TOPIC = "/tf"
ROUND_TOPIC = "/episode/round"
WORLD_FRAME = "world"
CONFIG_PREFIX = "config/"
IMAGE_FORMATS = ("jpeg", "png")
ROUND_SCHEMA_NAME = "echoarena.RoundMarker"
ROUND_SCHEMA = {
    "title": ROUND_SCHEMA_NAME,
    "description": "End of one round of an EchoArena episode: every message before it belongs to a finished round",
    "type": "object",
    "properties": {
        "round": {"type": "integer", "description": "1-based round number"},
        "steps": {"type": "integer", "description": "steps executed so far, this round included"},
        "timings": {"type": "object", "additionalProperties": {"type": "number"}},
    },
    "required": ["round", "steps"],
}
MCAP_MAGIC = b"\x89MCAP0\r\n"
_NAME_RE = re.compile(r"^[A-Za-z0-9_.-]+$")
_EE_RE = re.compile(r"^ee_\d+$")


def ee_frame(arm: int) -> str:
    """The tf child frame of arm ``arm``'s end effector (shared by writer and readers)."""
    return f"ee_{arm}"


def step_time_ns(start_ns: int, k: int, fps: float) -> int:
    """Log time of step ``k`` (0 = the initial observation), so every reader agrees on the clock."""
    return start_ns + round(k / fps * 1e9)


def rotation_to_quaternion(rot: np.ndarray) -> np.ndarray:
    """3×3 rotation → unit quaternion (x, y, z, w), w ≥ 0 (Shepperd's method, ``storage.rotations``)."""
    return matrix_to_quat(np.asarray(rot, dtype=np.float64))


def quaternion_to_rotation(q: np.ndarray) -> np.ndarray:
    """Quaternion (x, y, z, w) → 3×3 rotation; normalised first so a reader never gets a skewed matrix."""
    return quat_to_matrix(np.asarray(q, dtype=np.float64))


def encode_image(rgb: np.ndarray, image_format: str) -> bytes:
    """RGB uint8 [H, W, 3] → JPEG or PNG bytes, the payload of a foxglove.CompressedImage."""
    buf = io.BytesIO()
    img = Image.fromarray(np.ascontiguousarray(rgb), mode="RGB")
    if image_format == "jpeg":
        img.save(buf, format="JPEG", quality=92)
    else:
        img.save(buf, format="PNG", compress_level=1)
    return buf.getvalue()


def flatten_result(result: Mapping[str, Any], prefix: str = "") -> dict[str, str]:
    """Judge output → flat str→str (MCAP metadata holds only strings); nested keys join with '.', others are JSON."""
    out: dict[str, str] = {}
    for key, value in result.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            out.update(flatten_result(value, prefix=f"{name}."))
        elif isinstance(value, str):
            out[name] = value
        else:
            out[name] = json.dumps(value, default=str)
    return out


def config_json(config: Mapping[str, Any]) -> bytes:
    """Deterministic JSON so a recovered file carries byte-identical config attachments."""
    return json.dumps(config, sort_keys=True, indent=2).encode()


def is_finished_mcap(path: Path) -> bool:
    """Whether ``path`` ends with the MCAP magic, i.e. its writer got as far as the footer."""
    try:
        size = path.stat().st_size
        if size < 2 * len(MCAP_MAGIC):
            return False
        with open(path, "rb") as f:
            head = f.read(len(MCAP_MAGIC))
            f.seek(-len(MCAP_MAGIC), os.SEEK_END)
            return head == MCAP_MAGIC and f.read() == MCAP_MAGIC
    except OSError:
        return False


def _open_new(path: Path) -> BinaryIO:
    """Create ``path`` for writing, refusing to clobber an existing log: a partial one is still recoverable."""
    if path.exists() and path.stat().st_size > 0:
        if is_finished_mcap(path):
            raise FileExistsError(f"{path} is already a finished episode log; refusing to overwrite it")
        raise FileExistsError(
            f"{path} already exists and is not a finished log (a killed run?); recover it with "
            "`echoarena inspect --recover OUT` or delete it first"
        )
    path.parent.mkdir(parents=True, exist_ok=True)
    f = open(path, "wb" if path.exists() else "xb")  # closed by EpisodeLog.close
    try:
        fd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(fd)  # the directory entry survives a crash too
        finally:
            os.close(fd)
    except OSError:
        pass
    return f


def _timestamp(ns: int) -> Timestamp:
    return Timestamp(seconds=ns // 1_000_000_000, nanos=ns % 1_000_000_000)


def _check_name(arg: str, name: Any) -> str:
    """Camera and config names become topic and file names, so keep them to a safe alphabet."""
    if not isinstance(name, str) or not _NAME_RE.match(name):
        raise ValueError(f"{arg}: {name!r} must be a non-empty string of letters, digits, '_', '.' or '-'")
    return name


def _check_finite(name: str, arr: np.ndarray) -> None:
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} contains NaN or inf")


def _check_poses(name: str, poses: np.ndarray) -> None:
    """World-frame SE(3): finite, bottom row 0 0 0 1, orthonormal rotation (catches transposed or raw matrices)."""
    _check_finite(name, poses)
    if not np.allclose(poses[..., 3, :], [0.0, 0.0, 0.0, 1.0], atol=1e-6):
        raise ValueError(f"{name} must be homogeneous 4×4 transforms (bottom row 0 0 0 1)")
    rot = poses[..., :3, :3]
    gram = np.einsum("...ji,...jk->...ik", rot, rot)
    if not np.allclose(gram, np.eye(3), atol=1e-3):
        raise ValueError(f"{name} has a rotation block that is not orthonormal")


def _as_float_array(name: str, value: Any, shape_desc: str) -> np.ndarray:
    arr = np.asarray(value)
    if arr.dtype.kind not in "fiu":
        raise ValueError(f"{name} must be a float array {shape_desc}, got dtype {arr.dtype}")
    return arr.astype(np.float64)


@dataclass(frozen=True)
class LogHeader:
    """What an episode log declares before its first round: who and what it is, its channels and its clock."""

    meta: Mapping[str, str | int | float | None]
    cameras: list[str]
    joint_names: list[str]
    link_names: list[str] = field(default_factory=list)
    configs: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    image_format: str = "jpeg"
    fps: float = 10.0
    start_ns: int | None = None  # None: now


def open_episode_log(
    path: str | Path,
    header: LogHeader,
    initial: Mapping[str, np.ndarray] | None = None,
    *,
    set_aside: bool = False,
) -> EpisodeLog:
    """Open a new episode log and, given ``initial`` frames, log them as the frame-0 observation.

    The one way the closed loop, the service and recovery start a log. ``set_aside`` renames a file already at
    ``path`` (left by an interrupted run) to ``*.mcap.interrupted`` instead of refusing to open: it is kept, never
    overwritten."""
    path = Path(path)
    if set_aside and path.exists():
        path.rename(path.with_suffix(".mcap.interrupted"))
    log = EpisodeLog(
        path,
        header.meta,
        cameras=list(header.cameras),
        joint_names=list(header.joint_names),
        configs=header.configs,
        image_format=header.image_format,
        fps=header.fps,
        link_names=list(header.link_names),
        start_ns=header.start_ns,
    )
    if initial is not None:
        try:
            log.write_initial(initial)
        except BaseException:
            log.close()
            path.unlink(missing_ok=True)  # ours, holding nothing but a header
            raise
    return log


class EpisodeLog:
    """Writes one episode as MCAP: camera images, joint commands, end-effector/link transforms and round markers.

    Step ``k`` (1 = first executed action, 0 = the initial observation) is logged at
    ``start_ns + round(k / fps * 1e9)``. Every ``write_round`` ends durable on disk. One writer per episode:
    an instance is not thread-safe.
    """

    def __init__(
        self,
        path: str | Path,
        meta: Mapping[str, str | int | float | None],
        cameras: list[str],
        joint_names: list[str],
        configs: Mapping[str, Mapping[str, Any]] | None = None,
        image_format: str = "jpeg",
        fps: float = 10.0,
        link_names: list[str] | None = None,
        *,
        start_ns: int | None = None,
    ):
        self._path = Path(path)
        self._meta = self._check_meta(meta)
        self._cameras = [_check_name("cameras", c) for c in cameras]
        self._joint_names = self._check_joint_names(joint_names)
        self._links = [self._check_link(n) for n in (link_names or [])]
        if len(set(self._cameras)) != len(self._cameras) or len(set(self._links)) != len(self._links):
            raise ValueError("cameras and link_names must not contain duplicates")
        if image_format not in IMAGE_FORMATS:
            raise ValueError(f"image_format must be one of {IMAGE_FORMATS}, got {image_format!r}")
        if not isinstance(fps, int | float) or not math.isfinite(fps) or fps <= 0:
            raise ValueError(f"fps must be a positive number, got {fps!r}")
        config_blobs = self._check_configs(configs or {})
        self._format = image_format
        self._fps = float(fps)
        self._start_ns = time.time_ns() if start_ns is None else int(start_ns)
        self._sizes: dict[str, tuple[int, int]] = {}
        self._arms: int | None = None
        self._rounds = 0
        self._steps = 0
        self._initial_written = False
        self._closed = False
        self._file = _open_new(self._path)
        try:
            self._writer = Writer(self._file, compression=CompressionType.ZSTD, enable_data_crcs=True)
            self._writer.start(profile="", library=f"echoarena-storage/{FORMAT_VERSION}; {LIBRARY_IDENTIFIER}")
            self._write_header_records(config_blobs)
            self._register_channels()
            self._sync()
        except BaseException:
            self._file.close()
            raise

    # ---- properties -------------------------------------------------------------------------------------------

    @property
    def path(self) -> Path:
        return self._path

    @property
    def rounds(self) -> int:
        return self._rounds

    @property
    def steps(self) -> int:
        return self._steps

    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def start_ns(self) -> int:
        return self._start_ns

    # ---- validation ---------------------------------------------------------------------------------------------

    @staticmethod
    def _check_meta(meta: Mapping[str, Any]) -> dict[str, str]:
        """MCAP metadata is str→str; None becomes '' so the key still says the field exists."""
        if not isinstance(meta, Mapping):
            raise ValueError(f"meta must be a dict of str → str/int/float/None, got {type(meta).__name__}")
        out: dict[str, str] = {}
        for key, value in meta.items():
            if not isinstance(key, str):
                raise ValueError(f"meta keys must be strings, got {key!r}")
            if value is not None and not isinstance(value, str | int | float):
                raise ValueError(f"meta[{key!r}] must be str, int, float or None, got {type(value).__name__}")
            out[key] = "" if value is None else str(value)
        return out

    @staticmethod
    def _check_joint_names(joint_names: list[str]) -> list[str]:
        if not joint_names or not all(isinstance(n, str) and n for n in joint_names):
            raise ValueError("joint_names must be a non-empty list of non-empty strings")
        if len(set(joint_names)) != len(joint_names):
            raise ValueError("joint_names must not contain duplicates")
        return list(joint_names)

    @staticmethod
    def _check_link(name: Any) -> str:
        if not isinstance(name, str) or not name or name == WORLD_FRAME or _EE_RE.match(name):
            raise ValueError(f"link name {name!r} must be a non-empty string other than 'world' and 'ee_<i>'")
        return name

    @staticmethod
    def _check_configs(configs: Mapping[str, Mapping[str, Any]]) -> dict[str, bytes]:
        blobs = {}
        for name, config in configs.items():
            _check_name("configs", name)
            try:
                blobs[name] = config_json(config)
            except (TypeError, ValueError) as e:
                raise ValueError(f"configs[{name!r}] is not JSON-serialisable: {e}") from e
        return blobs

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError(f"EpisodeLog({self._path}) is closed; it accepts no more writes")

    def _check_image(self, name: str, camera: str, img: np.ndarray) -> None:
        if img.dtype != np.uint8 or img.ndim != 3 or img.shape[-1] != 3:
            raise ValueError(f"{name} must be uint8 [H, W, 3], got {img.dtype} {list(img.shape)}")
        size = self._sizes.setdefault(camera, (img.shape[0], img.shape[1]))
        if size != img.shape[:2]:
            got = f"{img.shape[0]}×{img.shape[1]}"
            raise ValueError(f"{name} is {got} but camera {camera!r} logged {size[0]}×{size[1]} before")

    def _check_cameras(self, arg: str, frames: Mapping[str, Any]) -> None:
        unknown = sorted(set(frames) - set(self._cameras))
        missing = [c for c in self._cameras if c not in frames]
        if unknown:
            raise ValueError(f"{arg} has camera(s) {unknown} not declared in cameras={self._cameras}")
        if missing:
            raise ValueError(f"{arg} is missing camera(s) {missing}")

    def _check_round(
        self,
        frames: Mapping[str, np.ndarray],
        commands: Any,
        ee_poses: Any,
        link_poses: Mapping[str, Any] | None,
    ) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray, dict[str, np.ndarray]]:
        """Validate a whole round before writing any of it, so a bad call leaves the file untouched."""
        dof = len(self._joint_names)
        cmd = _as_float_array("commands", commands, f"[T, {dof}]")
        if cmd.ndim != 2 or cmd.shape[1] != dof or cmd.shape[0] == 0:
            raise ValueError(f"commands must be [T, {dof}] with T ≥ 1 (dof = len(joint_names)), got {list(cmd.shape)}")
        _check_finite("commands", cmd)
        steps = cmd.shape[0]
        imgs = self._check_frames(frames, steps)
        ee = _as_float_array("ee_poses", ee_poses, "[T, arms, 4, 4]")
        if ee.ndim != 4 or ee.shape[0] != steps or ee.shape[2:] != (4, 4) or ee.shape[1] == 0:
            raise ValueError(f"ee_poses must be [T={steps}, arms, 4, 4], got {list(ee.shape)}")
        if self._arms is not None and ee.shape[1] != self._arms:
            raise ValueError(f"ee_poses has {ee.shape[1]} arms but earlier rounds logged {self._arms}")
        _check_poses("ee_poses", ee)
        links = self._check_links(link_poses or {}, steps)
        return imgs, cmd, ee, links

    def _check_frames(self, frames: Mapping[str, Any], steps: int) -> dict[str, Any]:
        """A round's images: every declared camera, T entries each (``None`` where a step logs no image)."""
        self._check_cameras("frames", frames)
        imgs = {}
        for cam in self._cameras:
            given = frames[cam]
            if isinstance(given, (list, tuple)) and any(f is None for f in given):
                # Sparse: a step whose frame was not rendered (``None``) logs no image; the others are checked.
                if len(given) != steps:
                    raise ValueError(f"frames[{cam!r}] must hold T={steps} entries like commands, got {len(given)}")
                arr = [None if f is None else np.asarray(f) for f in given]
            else:
                arr = np.asarray(given)
                if arr.ndim != 4 or arr.shape[0] != steps:
                    raise ValueError(
                        f"frames[{cam!r}] must be [T={steps}, H, W, 3] like commands, got {list(arr.shape)}"
                    )
            for t in range(steps):
                if arr[t] is not None:
                    self._check_image(f"frames[{cam!r}][{t}]", cam, arr[t])
            imgs[cam] = arr
        return imgs

    def _check_links(self, link_poses: Mapping[str, Any], steps: int) -> dict[str, np.ndarray]:
        unknown = sorted(set(link_poses) - set(self._links))
        missing = [n for n in self._links if n not in link_poses]
        if unknown:
            raise ValueError(f"link_poses has link(s) {unknown} not declared in link_names={self._links}")
        if missing:
            raise ValueError(f"link_poses is missing link(s) {missing}")
        out = {}
        for name in self._links:
            arr = _as_float_array(f"link_poses[{name!r}]", link_poses[name], "[T, 4, 4]")
            if arr.shape != (steps, 4, 4):
                raise ValueError(f"link_poses[{name!r}] must be [T={steps}, 4, 4], got {list(arr.shape)}")
            _check_poses(f"link_poses[{name!r}]", arr)
            out[name] = arr
        return out

    @staticmethod
    def _check_timings(timings: Mapping[str, Any] | None) -> dict[str, float]:
        out = {}
        for key, value in (timings or {}).items():
            if not isinstance(key, str) or not isinstance(value, int | float) or not math.isfinite(value):
                raise ValueError(f"timings must map str → finite number, got {key!r}: {value!r}")
            out[key] = float(value)
        return out

    # ---- writing ------------------------------------------------------------------------------------------------

    def _write_header_records(self, config_blobs: Mapping[str, bytes]) -> None:
        self._writer.add_metadata(EPISODE_METADATA, self._meta)
        self._writer.add_metadata(
            LOG_METADATA,
            {
                "format_version": FORMAT_VERSION,
                "start_ns": str(self._start_ns),
                "fps": repr(self._fps),
                "image_format": self._format,
                "cameras": json.dumps(self._cameras),
                "joint_names": json.dumps(self._joint_names),
                "link_names": json.dumps(self._links),
            },
        )
        for name, blob in config_blobs.items():
            self._add_attachment(f"{CONFIG_PREFIX}{name}.json", blob, "application/json")

    def _register_channels(self) -> None:
        image_schema = register_schema(self._writer, CompressedImage)
        self._camera_channels = {
            cam: self._writer.register_channel(f"{CAMERA_TOPIC}{cam}", "protobuf", image_schema)
            for cam in self._cameras
        }
        self._joints_channel = self._writer.register_channel(
            JOINTS_TOPIC, "protobuf", register_schema(self._writer, JointStates)
        )
        self._tf_channel = self._writer.register_channel(
            TF_TOPIC, "protobuf", register_schema(self._writer, FrameTransforms)
        )
        round_schema = self._writer.register_schema(ROUND_SCHEMA_NAME, "jsonschema", json.dumps(ROUND_SCHEMA).encode())
        self._round_channel = self._writer.register_channel(ROUND_TOPIC, "json", round_schema)

    def _add_attachment(self, name: str, data: bytes, media_type: str) -> None:
        now = time.time_ns()
        self._writer.add_attachment(create_time=now, log_time=now, name=name, media_type=media_type, data=data)

    def _add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        self._check_open()
        self._writer.add_metadata(name, dict(data))

    def _sync(self) -> None:
        """Close the open chunk and push it to the disk: after this a SIGKILL loses nothing written so far."""
        self._writer.flush()
        self._file.flush()
        os.fsync(self._file.fileno())

    def _time(self, k: int) -> int:
        return step_time_ns(self._start_ns, k, self._fps)

    def _message(self, channel: int, t: int, data: bytes) -> None:
        self._writer.add_message(channel_id=channel, log_time=t, publish_time=t, data=data)

    def _write_images(self, k: int, images: Mapping[str, bytes]) -> None:
        t = self._time(k)
        for cam in self._cameras:
            if images[cam] is None:  # this step's frame was not rendered (a sparse log)
                continue
            msg = CompressedImage(timestamp=_timestamp(t), frame_id=cam, data=images[cam], format=self._format)
            self._message(self._camera_channels[cam], t, msg.SerializeToString())

    def _write_step(
        self, k: int, images: Mapping[str, bytes], command: np.ndarray, ee: np.ndarray, links: Mapping[str, np.ndarray]
    ) -> None:
        """All messages of step ``k``: images, then joint command, then transforms (the order readers expect)."""
        t = self._time(k)
        self._write_images(k, images)
        joints = [JointState(name=n, position=float(v)) for n, v in zip(self._joint_names, command, strict=True)]
        self._message(self._joints_channel, t, JointStates(timestamp=_timestamp(t), joints=joints).SerializeToString())
        frames = [(ee_frame(i), pose) for i, pose in enumerate(ee)] + [(n, links[n]) for n in self._links]
        tfs = [self._transform(t, child, pose) for child, pose in frames]
        self._message(self._tf_channel, t, FrameTransforms(transforms=tfs).SerializeToString())

    @staticmethod
    def _transform(t: int, child: str, pose: np.ndarray) -> FrameTransform:
        x, y, z = (float(v) for v in pose[:3, 3])
        qx, qy, qz, qw = (float(v) for v in rotation_to_quaternion(pose[:3, :3]))
        return FrameTransform(
            timestamp=_timestamp(t),
            parent_frame_id=WORLD_FRAME,
            child_frame_id=child,
            translation=Vector3(x=x, y=y, z=z),
            rotation=Quaternion(x=qx, y=qy, z=qz, w=qw),
        )

    def _write_marker(self, timings: Mapping[str, float]) -> None:
        marker = {"round": self._rounds, "steps": self._steps, "timings": dict(timings)}
        self._message(self._round_channel, self._time(self._steps), json.dumps(marker).encode())

    def write_initial(self, frames: Mapping[str, np.ndarray]) -> None:
        """Log the frame-0 observation (at ``start_ns``) that conditions the first round."""
        self._check_open()
        if self._initial_written or self._rounds:
            raise RuntimeError("write_initial must be called once, before the first write_round")
        self._check_cameras("frames", frames)
        arrays = {cam: np.asarray(frames[cam]) for cam in self._cameras}
        for cam, arr in arrays.items():
            self._check_image(f"frames[{cam!r}]", cam, arr)
        self._write_initial_encoded({cam: encode_image(arr, self._format) for cam, arr in arrays.items()})

    def _write_initial_encoded(self, images: Mapping[str, bytes]) -> None:
        self._write_images(0, images)
        self._initial_written = True
        self._sync()

    def write_round(
        self,
        frames: Mapping[str, np.ndarray],
        commands: np.ndarray,
        ee_poses: np.ndarray,
        link_poses: Mapping[str, np.ndarray] | None = None,
        timings: Mapping[str, float] | None = None,
        *,
        trusted: bool = False,
    ) -> None:
        """Log one round of T steps and make it durable; nothing is written if any argument is invalid.

        ``frames[cam]`` is ``[T, H, W, 3]``, or a list of T frames where ``None`` marks a step that was not
        rendered (the closed loop's ``frame_every``): that step logs its joints and transforms but no image.
        ``trusted``: the commands were validated where they entered and the poses are their forward kinematics
        (float64 arrays of the declared shapes), so only the frames and timings are checked here."""
        self._check_open()
        if trusted:
            cmd, ee = np.asarray(commands), np.asarray(ee_poses)
            imgs, links = self._check_frames(frames, cmd.shape[0]), {n: link_poses[n] for n in self._links}
        else:
            imgs, cmd, ee, links = self._check_round(frames, commands, ee_poses, link_poses)
        clean_timings = self._check_timings(timings)
        steps = cmd.shape[0]
        encoded = {
            cam: [None if imgs[cam][t] is None else encode_image(imgs[cam][t], self._format) for t in range(steps)]
            for cam in self._cameras
        }
        self._write_round_encoded(encoded, cmd, ee, links, clean_timings)

    def _write_round_encoded(
        self,
        images: Mapping[str, list[bytes]],
        commands: np.ndarray,
        ee_poses: np.ndarray,
        link_poses: Mapping[str, np.ndarray],
        timings: Mapping[str, float],
    ) -> None:
        """Write an already validated and encoded round (also how ``recover`` copies rounds without re-encoding)."""
        self._arms = ee_poses.shape[1]
        for t in range(commands.shape[0]):
            step_images = {cam: images[cam][t] for cam in self._cameras}
            step_links = {n: link_poses[n][t] for n in self._links}
            self._write_step(self._steps + t + 1, step_images, commands[t], ee_poses[t], step_links)
        self._steps += commands.shape[0]
        self._rounds += 1
        self._write_marker(timings)
        self._sync()

    def close(self, result: Mapping[str, Any] | None = None) -> None:
        """Write the judge result (if any) and the MCAP summary/footer; calling it again does nothing."""
        if self._closed:
            return
        try:
            if result is not None:
                self._writer.add_metadata(RESULT_METADATA, flatten_result(result))
            self._writer.finish()
            self._file.flush()
            os.fsync(self._file.fileno())
        finally:
            self._closed = True
            self._file.close()

    def __enter__(self) -> EpisodeLog:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        """Finish the file even when the episode raised, noting why, so the rounds already run stay readable."""
        if exc is not None and not self._closed:
            self._writer.add_metadata(ABORTED_METADATA, {"error": f"{type(exc).__name__}: {exc}"[:2000]})
        self.close()

    def __repr__(self) -> str:
        state = "closed" if self._closed else "open"
        return f"EpisodeLog({str(self._path)!r}, rounds={self._rounds}, steps={self._steps}, {state})"

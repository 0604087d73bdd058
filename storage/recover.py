"""Read episode logs back, finished or cut short, and rebuild a finished file from the complete rounds.

A log whose writer was killed has no footer or index; it is read record by record up to the cut. Only
messages up to the last round marker count (plus the initial frames): each marker is written after its
round and fsynced with it, so every round before it is whole, and anything after it is a half-written round.
"""

from __future__ import annotations

import io
import json
import re
import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.JointStates_pb2 import JointStates
from google.protobuf.message import DecodeError
from mcap.exceptions import EndOfFile, InvalidMagic
from mcap.reader import make_reader
from mcap.records import Attachment, Channel, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from PIL import Image

from storage.episode_log import (
    CAMERA_TOPIC,
    CONFIG_PREFIX,
    EPISODE_METADATA,
    JOINTS_TOPIC,
    LOG_METADATA,
    RESULT_METADATA,
    ROUND_TOPIC,
    TF_TOPIC,
    EpisodeLog,
    LogHeader,
    is_finished_mcap,
    open_episode_log,
    quaternion_to_rotation,
)

RECOVERED_METADATA = "recovered"
_OWN_METADATA = {EPISODE_METADATA, LOG_METADATA, RESULT_METADATA, RECOVERED_METADATA}
_EE_RE = re.compile(r"^ee_(\d+)$")


class EpisodeReadError(ValueError):
    """The file is not an MCAP file, or not an EchoArena episode log: bad input, not a bug."""


@dataclass
class RawMessage:
    """One message as stored, with the topic and schema it came on (file order is kept)."""

    topic: str
    schema: str
    schema_encoding: str
    message_encoding: str
    log_time: int
    data: bytes


@dataclass
class RawScan:
    """Every record that could be read from a file, and why reading stopped early (if it did)."""

    path: Path
    messages: list[RawMessage] = field(default_factory=list)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    attachments: dict[str, bytes] = field(default_factory=dict)
    attachment_types: dict[str, str] = field(default_factory=dict)
    has_footer: bool = False
    error: str | None = None
    indexed: bool = False


@dataclass
class EpisodeContent:
    """What an episode log holds, as arrays; only whole rounds (``frames[cam][i]`` is step ``i + 1``)."""

    path: str
    meta: dict[str, str]
    result: dict[str, str] | None
    cameras: list[str]
    joint_names: list[str]
    link_names: list[str]
    fps: float
    start_ns: int
    image_format: str
    initial_frames: dict[str, Any]  # camera → encoded bytes, or [H, W, 3] uint8 with decode=True
    frames: dict[str, list[Any]]  # camera → one entry per step (None: a step logged without an image)
    commands: np.ndarray  # [N, dof]
    ee_poses: np.ndarray  # [N, arms, 4, 4]
    link_poses: dict[str, np.ndarray]  # link → [N, 4, 4]
    round_markers: list[dict[str, Any]]
    attachments: dict[str, bytes]
    attachment_types: dict[str, str]  # attachment → media type
    metadata: dict[str, dict[str, str]]  # every metadata record by name
    complete: bool  # read to the footer with no error: the writer closed it and nothing is corrupt
    error: str | None = None  # why reading stopped early, if it did
    dropped_messages: int = 0  # messages of a half-written round after the last marker

    @property
    def rounds(self) -> int:
        return len(self.round_markers)

    @property
    def steps(self) -> int:
        return int(self.commands.shape[0])

    @property
    def timings(self) -> list[dict[str, float]]:
        return [dict(m.get("timings") or {}) for m in self.round_markers]


# ---- reading records ----------------------------------------------------------------------------------------


def _open_checked(path: Path) -> None:
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such file")
    if path.is_dir():
        raise EpisodeReadError(f"{path} is a directory, not an MCAP file")


def _raw(schema: Schema | None, channel: Channel, msg: Message) -> RawMessage:
    return RawMessage(
        topic=channel.topic,
        schema=schema.name if schema else "",
        schema_encoding=schema.encoding if schema else "",
        message_encoding=channel.message_encoding,
        log_time=msg.log_time,
        data=bytes(msg.data),
    )


def _describe(e: BaseException) -> str:
    """One line naming why reading stopped; a short read is a truncated file, whatever raised it."""
    if isinstance(e, EndOfFile | struct.error):
        return "truncated: the file ends in the middle of a record"
    return f"{type(e).__name__}: {e}"


def _stream_records(path: Path, validate_crcs: bool) -> Iterator[Any]:
    with open(path, "rb") as f:
        yield from StreamReader(f, validate_crcs=validate_crcs).records


def scan_stream(path: Path, validate_crcs: bool = True) -> RawScan:
    """Read records front to back until the end or the first unreadable byte (a cut or corruption)."""
    _open_checked(path)
    scan = RawScan(path=path)
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    try:
        for record in _stream_records(path, validate_crcs):
            _add_record(scan, record, schemas, channels)
    except InvalidMagic as e:
        if not scan.metadata and not scan.messages:
            raise EpisodeReadError(f"{path} is not an MCAP file") from e
        scan.error = _describe(e)
    except Exception as e:  # any parse failure marks where the readable part ends
        if not scan.metadata and not scan.messages and not _has_magic(path):
            raise EpisodeReadError(f"{path} is not an MCAP file") from e
        scan.error = _describe(e)
    return scan


def _has_magic(path: Path) -> bool:
    with open(path, "rb") as f:
        return f.read(8) == b"\x89MCAP0\r\n"


def _add_record(scan: RawScan, record: Any, schemas: dict[int, Schema], channels: dict[int, Channel]) -> None:
    if isinstance(record, Schema):
        schemas[record.id] = record
    elif isinstance(record, Channel):
        channels[record.id] = record
    elif isinstance(record, Message):
        channel = channels.get(record.channel_id)
        if channel is None:
            raise EpisodeReadError(f"message on unknown channel {record.channel_id}")
        scan.messages.append(_raw(schemas.get(channel.schema_id), channel, record))
    elif isinstance(record, Metadata):
        scan.metadata[record.name] = dict(record.metadata)
    elif isinstance(record, Attachment):
        scan.attachments[record.name] = bytes(record.data)
        scan.attachment_types[record.name] = record.media_type
    elif isinstance(record, Footer):
        scan.has_footer = True


def scan_indexed(path: Path) -> RawScan:
    """Read a finished file through its summary and chunk indexes (validating chunk CRCs)."""
    _open_checked(path)
    scan = RawScan(path=path, has_footer=True, indexed=True)
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        for schema, channel, msg in reader.iter_messages(log_time_order=False):
            scan.messages.append(_raw(schema, channel, msg))
        for record in reader.iter_metadata():
            scan.metadata[record.name] = dict(record.metadata)
        for att in reader.iter_attachments():
            scan.attachments[att.name] = bytes(att.data)
            scan.attachment_types[att.name] = att.media_type
    return scan


def scan(path: str | Path) -> RawScan:
    """Indexed read for a finished file, falling back to a front-to-back read if its index or data is damaged."""
    p = Path(path)
    _open_checked(p)
    if is_finished_mcap(p):
        try:
            return scan_indexed(p)
        except Exception as e:  # damaged index or chunk: salvage what a linear read can
            fallback = scan_stream(p)
            fallback.error = fallback.error or f"index unreadable ({_describe(e)})"
            return fallback
    return scan_stream(p)


# ---- rebuilding arrays --------------------------------------------------------------------------------------


@dataclass
class ScannedHeader:
    """What a scanned log's header records (cameras, joint and link names, rate, start, image format): enough to
    split its messages into rounds and to write a recovered copy."""

    cameras: list[str]
    joint_names: list[str]
    link_names: list[str]
    fps: float
    start_ns: int
    image_format: str


def scanned_header(raw: RawScan) -> ScannedHeader:
    info = raw.metadata.get(LOG_METADATA)
    if info is None:
        raise EpisodeReadError(
            f"{raw.path} has no '{LOG_METADATA}' metadata: not an EchoArena episode log, or cut before its header"
        )
    try:
        return ScannedHeader(
            cameras=list(json.loads(info["cameras"])),
            joint_names=list(json.loads(info["joint_names"])),
            link_names=list(json.loads(info.get("link_names", "[]"))),
            fps=float(info["fps"]),
            start_ns=int(info["start_ns"]),
            image_format=info["image_format"],
        )
    except (KeyError, ValueError, TypeError) as e:
        raise EpisodeReadError(f"{raw.path}: malformed '{LOG_METADATA}' metadata ({e})") from e


@dataclass
class SplitMessages:
    """Messages sorted into the initial observation, whole rounds, and a trailing half-written round."""

    initial: dict[str, RawMessage]
    committed: list[RawMessage]
    markers: list[dict[str, Any]]
    marker_messages: list[RawMessage]
    pending: list[RawMessage]


def split_messages(raw: RawScan, header: ScannedHeader) -> SplitMessages:
    """Keep what the last round marker vouches for; the initial frames were fsynced on their own."""
    initial: dict[str, RawMessage] = {}
    committed: list[RawMessage] = []
    pending: list[RawMessage] = []
    markers: list[dict[str, Any]] = []
    marker_messages: list[RawMessage] = []
    for m in raw.messages:
        cam = m.topic[len(CAMERA_TOPIC) :] if m.topic.startswith(CAMERA_TOPIC) else None
        if cam is not None and m.log_time == header.start_ns and cam not in initial and not markers:
            initial[cam] = m
        elif m.topic == ROUND_TOPIC:
            markers.append(json.loads(m.data))
            marker_messages.append(m)
            committed.extend(pending)
            pending = []
        else:
            pending.append(m)
    if set(initial) != set(header.cameras):
        initial = {}  # killed while writing the initial observation: it is incomplete
    return SplitMessages(initial, committed, markers, marker_messages, pending)


def decode_image(data: bytes) -> np.ndarray:
    """Encoded JPEG/PNG → RGB uint8 [H, W, 3]."""
    with Image.open(io.BytesIO(data)) as img:
        return np.asarray(img.convert("RGB"))


def _pose(translation: Any, rotation: Any) -> np.ndarray:
    pose = np.eye(4)
    pose[:3, :3] = quaternion_to_rotation(np.array([rotation.x, rotation.y, rotation.z, rotation.w]))
    pose[:3, 3] = [translation.x, translation.y, translation.z]
    return pose


def _tf_poses(data: bytes) -> tuple[dict[int, np.ndarray], dict[str, np.ndarray]]:
    ee: dict[int, np.ndarray] = {}
    links: dict[str, np.ndarray] = {}
    for tf in FrameTransforms.FromString(data).transforms:
        pose = _pose(tf.translation, tf.rotation)
        match = _EE_RE.match(tf.child_frame_id)
        if match:
            ee[int(match.group(1))] = pose
        else:
            links[tf.child_frame_id] = pose
    return ee, links


def _arrays(
    committed: list[RawMessage], header: ScannedHeader, decode: bool
) -> tuple[dict, np.ndarray, np.ndarray, dict]:
    frames: dict[str, list[Any]] = {cam: [] for cam in header.cameras}
    commands: list[list[float]] = []
    ee_poses: list[np.ndarray] = []
    link_poses: dict[str, list[np.ndarray]] = {n: [] for n in header.link_names}
    for m in committed:
        if m.topic.startswith(CAMERA_TOPIC):
            data = CompressedImage.FromString(m.data).data
            cam_frames = frames.setdefault(m.topic[len(CAMERA_TOPIC) :], [])
            # A step's images precede its JointStates; a step without an image (sparse log) reads as None.
            cam_frames.extend([None] * (len(commands) - len(cam_frames)))
            cam_frames.append(decode_image(data) if decode else data)
        elif m.topic == JOINTS_TOPIC:
            commands.append([j.position for j in JointStates.FromString(m.data).joints])
        elif m.topic == TF_TOPIC:
            ee, links = _tf_poses(m.data)
            ee_poses.append(np.stack([ee[i] for i in sorted(ee)]) if ee else np.zeros((0, 4, 4)))
            for name, pose in links.items():
                link_poses.setdefault(name, []).append(pose)
    for cam_frames in frames.values():
        cam_frames.extend([None] * (len(commands) - len(cam_frames)))
    dof = len(header.joint_names)
    cmd = np.array(commands, dtype=np.float64).reshape(len(commands), dof)
    arms = ee_poses[0].shape[0] if ee_poses else 0
    ee_arr = np.stack(ee_poses) if ee_poses else np.zeros((0, arms, 4, 4))
    links_arr = {n: np.stack(p) if p else np.zeros((0, 4, 4)) for n, p in link_poses.items()}
    return frames, cmd, ee_arr, links_arr


def content_from_scan(raw: RawScan, decode: bool = False) -> EpisodeContent:
    """Arrays of the whole rounds in a scan; the trailing half round (if any) is counted, not returned."""
    header = scanned_header(raw)
    try:
        split = split_messages(raw, header)
        frames, cmd, ee, links = _arrays(split.committed, header, decode)
        initial = {}
        for cam, m in split.initial.items():
            data = CompressedImage.FromString(m.data).data
            initial[cam] = decode_image(data) if decode else data
    except (ValueError, KeyError, TypeError, OSError, DecodeError) as e:
        raise EpisodeReadError(f"{raw.path}: messages do not form an episode ({_describe(e)})") from e
    return EpisodeContent(
        path=str(raw.path),
        meta=dict(raw.metadata.get(EPISODE_METADATA, {})),
        result=dict(raw.metadata[RESULT_METADATA]) if RESULT_METADATA in raw.metadata else None,
        cameras=header.cameras,
        joint_names=header.joint_names,
        link_names=header.link_names,
        fps=header.fps,
        start_ns=header.start_ns,
        image_format=header.image_format,
        initial_frames=initial,
        frames=frames,
        commands=cmd,
        ee_poses=ee,
        link_poses=links,
        round_markers=split.markers,
        attachments=dict(raw.attachments),
        attachment_types=dict(raw.attachment_types),
        metadata=dict(raw.metadata),
        complete=raw.has_footer and raw.error is None,
        error=raw.error,
        dropped_messages=len(split.pending),
    )


def read_episode(path: str | Path, decode: bool = False) -> EpisodeContent:
    """Everything a log holds in whole rounds; works on finished, killed and truncated files alike."""
    return content_from_scan(scan(path), decode=decode)


# ---- recovery -----------------------------------------------------------------------------------------------


def _configs(content: EpisodeContent) -> tuple[dict[str, Any], dict[str, bytes]]:
    """Split attachments into configs EpisodeLog writes itself and others copied verbatim."""
    configs: dict[str, Any] = {}
    others: dict[str, bytes] = {}
    for name, data in content.attachments.items():
        stem = name[len(CONFIG_PREFIX) : -len(".json")] if name.startswith(CONFIG_PREFIX) else ""
        try:
            if stem and name.endswith(".json"):
                configs[stem] = json.loads(data)
                continue
        except ValueError:
            pass
        others[name] = data
    return configs, others


def _round_slices(content: EpisodeContent) -> Iterator[tuple[int, int, dict[str, float]]]:
    start = 0
    for marker in content.round_markers:
        end = int(marker["steps"])
        yield start, end, {k: float(v) for k, v in (marker.get("timings") or {}).items()}
        start = end


def _check_consistent(content: EpisodeContent) -> None:
    counts = {f"frames[{c!r}]": len(content.frames.get(c, [])) for c in content.cameras}
    counts["ee_poses"] = len(content.ee_poses)
    counts |= {f"link_poses[{n!r}]": len(p) for n, p in content.link_poses.items()}
    last = int(content.round_markers[-1]["steps"]) if content.round_markers else 0
    bad = {k: v for k, v in counts.items() if v != content.steps}
    if bad or last != content.steps:
        raise EpisodeReadError(
            f"{content.path}: whole rounds are inconsistent ({content.steps} commands, marker says {last}, {bad})"
        )


def _header(content: EpisodeContent) -> LogHeader:
    """The source's header: same cameras, joints, links, clock and configs."""
    configs, _ = _configs(content)
    return LogHeader(
        meta=content.meta,
        cameras=content.cameras,
        joint_names=content.joint_names,
        link_names=content.link_names,
        configs=configs,
        image_format=content.image_format,
        fps=content.fps,
        start_ns=content.start_ns,
    )


def _copy_into(log: EpisodeLog, content: EpisodeContent, src: Path) -> None:
    """Copy the whole rounds without re-encoding images, then the metadata, then finish the file."""
    _, others = _configs(content)
    for name, data in others.items():
        log._add_attachment(name, data, content.attachment_types.get(name, "application/octet-stream"))
    if content.initial_frames:
        log._write_initial_encoded(content.initial_frames)
    for a, b, timings in _round_slices(content):
        images = {cam: content.frames[cam][a:b] for cam in content.cameras}
        links = {n: content.link_poses[n][a:b] for n in content.link_names}
        log._write_round_encoded(images, content.commands[a:b], content.ee_poses[a:b], links, timings)
    for name, data in content.metadata.items():
        if name not in _OWN_METADATA:
            log._add_metadata(name, data)
    log._add_metadata(RECOVERED_METADATA, {"from": str(src), "rounds": str(content.rounds)})
    log.close(result=content.result)


def recover(path: str | Path, out_path: str | Path) -> EpisodeContent:
    """Write a new, finished log at ``out_path`` holding every whole round of ``path``; returns what was kept."""
    src, out = Path(path), Path(out_path)
    if out.exists():
        raise FileExistsError(f"{out} already exists; refusing to overwrite it")
    if src.resolve() == out.resolve():
        raise FileExistsError(f"{out} is the input file; recover into a new path")
    content = read_episode(src, decode=False)
    _check_consistent(content)
    log = open_episode_log(out, _header(content))  # the initial frames are copied encoded, below
    try:
        _copy_into(log, content, src)
    except BaseException:
        log.close()
        out.unlink(missing_ok=True)  # ours, and unfinished: leave no half-recovered file behind
        raise
    return content


__all__ = [
    "EpisodeContent",
    "EpisodeReadError",
    "RECOVERED_METADATA",
    "read_episode",
    "recover",
    "scan",
]

"""``echoarena inspect``: summarise, verify, export and recover episode logs from the command line.

Wire-up (in the CLI)::

    s = sub.add_parser("inspect", help="summarise, verify, export or recover an episode MCAP")
    storage.episode_inspect.add_arguments(s)
    s.set_defaults(func=storage.episode_inspect.run)

Exit codes: 0 fine, 1 the file has problems (printed), 2 bad input (one line on stderr, no traceback).
"""

from __future__ import annotations

import argparse
import io
import json
import struct
import sys
import zlib
from collections import Counter
from fractions import Fraction
from pathlib import Path
from typing import Any

import av
import numpy as np
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.JointStates_pb2 import JointStates
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.reader import make_reader
from PIL import Image

from storage.episode_log import (
    CAMERA_TOPIC,
    JOINTS_TOPIC,
    MCAP_MAGIC,
    ROUND_TOPIC,
    TF_TOPIC,
    is_finished_mcap,
    step_time_ns,
)
from storage.recover import (
    EpisodeContent,
    EpisodeReadError,
    RawMessage,
    RawScan,
    content_from_scan,
    read_episode,
    recover,
    scan,
    scan_stream,
    scanned_header,
    split_messages,
)

EXPECTED_SCHEMAS = {
    JOINTS_TOPIC: ("foxglove.JointStates", "protobuf"),
    TF_TOPIC: ("foxglove.FrameTransforms", "protobuf"),
    ROUND_TOPIC: ("echoarena.RoundMarker", "jsonschema"),
}
IMAGE_SCHEMA = ("foxglove.CompressedImage", "protobuf")
MAX_PROBLEMS_PER_KIND = 5
FOOTER_SIZE = 1 + 8 + 8 + 8 + 4  # opcode, length, summary_start, summary_offset_start, summary_crc


class InspectError(Exception):
    """Bad input for the inspect command (exit code 2)."""


# ---- summary ------------------------------------------------------------------------------------------------


def _topics(raw: RawScan) -> dict[str, dict[str, Any]]:
    counts = Counter(m.topic for m in raw.messages)
    schemas = {m.topic: m.schema for m in raw.messages}
    return {t: {"schema": schemas[t], "messages": counts[t]} for t in sorted(counts)}


def _duration_s(messages: list[RawMessage]) -> float:
    if not messages:
        return 0.0
    times = [m.log_time for m in messages]
    return (max(times) - min(times)) / 1e9


def summary(path: str | Path) -> dict[str, Any]:
    """Topics, counts, duration, rounds, steps, metadata, judge result, attachments and whether it was finished."""
    raw = scan(path)
    out: dict[str, Any] = {
        "path": str(path),
        "complete": raw.has_footer and raw.error is None,
        "has_footer": raw.has_footer,
        "error": raw.error,
        "topics": _topics(raw),
        "duration_s": round(_duration_s(raw.messages), 6),
        "attachments": {name: len(data) for name, data in raw.attachments.items()},
        "metadata_records": sorted(raw.metadata),
    }
    try:
        content = content_from_scan(raw)
    except EpisodeReadError as e:
        out.update(rounds=0, steps=0, episode=raw.metadata.get("episode", {}), result=None, not_an_episode=str(e))
        return out
    out.update(
        rounds=content.rounds,
        steps=content.steps,
        cameras=content.cameras,
        fps=content.fps,
        initial_frames=bool(content.initial_frames),
        unfinished_round_messages=content.dropped_messages,
        episode=content.meta,
        result=content.result,
        recovered=content.metadata.get("recovered"),
        aborted=content.metadata.get("aborted"),
    )
    return out


def format_summary(info: dict[str, Any]) -> str:
    """The summary as a few readable lines."""
    state = "finished" if info["complete"] else "NOT FINISHED" + (f" ({info['error']})" if info["error"] else "")
    lines = [f"{info['path']}: {state}"]
    lines.append(f"  rounds {info['rounds']}, steps {info['steps']}, duration {info['duration_s']:.2f} s")
    if info.get("unfinished_round_messages"):
        lines.append(f"  {info['unfinished_round_messages']} messages of a half-written round (dropped on recovery)")
    for title in ("episode", "result", "recovered", "aborted"):
        if info.get(title):
            lines.append(f"  {title}: " + ", ".join(f"{k}={v}" for k, v in info[title].items()))
    lines.append("  topics:")
    width = max((len(t) for t in info["topics"]), default=0)
    for topic, t in info["topics"].items():
        lines.append(f"    {topic:<{width}}  {t['schema']:<26} {t['messages']:>6}")
    for name, size in info["attachments"].items():
        lines.append(f"  attachment {name} ({size} B)")
    return "\n".join(lines)


# ---- verify -------------------------------------------------------------------------------------------------


class _Problems(list):
    """A problem list that keeps only the first few of each kind, so one bad file does not flood the terminal."""

    def __init__(self) -> None:
        super().__init__()
        self._kinds: Counter[str] = Counter()

    def add(self, kind: str, text: str) -> None:
        self._kinds[kind] += 1
        if self._kinds[kind] <= MAX_PROBLEMS_PER_KIND:
            self.append(text)
        elif self._kinds[kind] == MAX_PROBLEMS_PER_KIND + 1:
            self.append(f"(further {kind} problems not listed)")


def _check_summary_crc(path: Path, problems: _Problems) -> None:
    """The summary section has its own CRC in the footer; the stream reader does not check it, so we do."""
    with open(path, "rb") as f:
        data = f.read()
    footer = data[-(FOOTER_SIZE + len(MCAP_MAGIC)) : -len(MCAP_MAGIC)]
    if len(footer) != FOOTER_SIZE or footer[0] != Opcode.FOOTER:
        problems.add("index", "footer record missing or malformed")
        return
    summary_start, _, summary_crc = struct.unpack("<QQI", footer[9:])
    if summary_crc == 0 or summary_start == 0:
        return
    actual = zlib.crc32(data[summary_start : len(data) - len(MCAP_MAGIC) - 4])
    if actual != summary_crc:
        problems.add("index", f"summary section CRC mismatch (expected {summary_crc:#010x}, got {actual:#010x})")


def _check_index(path: Path, raw: RawScan, problems: _Problems) -> None:
    """A finished file's summary must agree with its data, or indexed readers (Foxglove) see something else."""
    try:
        with open(path, "rb") as f:
            reader = make_reader(f, validate_crcs=True)
            summ = reader.get_summary()
            indexed = sum(1 for _ in reader.iter_messages(log_time_order=False))
    except Exception as e:  # any failure here is a problem of the file
        problems.add("index", f"summary/index unreadable: {type(e).__name__}: {e}")
        return
    if indexed != len(raw.messages):
        problems.add("index", f"index lists {indexed} messages but the data section holds {len(raw.messages)}")
    if summ is not None and summ.statistics is not None and summ.statistics.message_count != len(raw.messages):
        problems.add("index", f"statistics count {summ.statistics.message_count} messages, found {len(raw.messages)}")


def _check_schemas(raw: RawScan, cameras: list[str], problems: _Problems) -> None:
    expected = dict(EXPECTED_SCHEMAS) | {f"{CAMERA_TOPIC}{c}": IMAGE_SCHEMA for c in cameras}
    seen = {m.topic: (m.schema, m.schema_encoding) for m in raw.messages}
    for topic, got in seen.items():
        if topic not in expected:
            problems.add("schema", f"unexpected topic {topic}")
        elif got != expected[topic]:
            problems.add("schema", f"{topic} has schema {got}, expected {expected[topic]}")


def _check_monotonic(raw: RawScan, problems: _Problems) -> None:
    last = -1
    for i, m in enumerate(raw.messages):
        if m.log_time < last:
            problems.add("time", f"log time goes backwards at message {i} ({m.topic})")
        last = max(last, m.log_time)


def _check_images(content: EpisodeContent, problems: _Problems) -> None:
    for cam in content.cameras:
        frames = ([content.initial_frames[cam]] if cam in content.initial_frames else []) + content.frames[cam]
        sizes = set()
        for i, data in enumerate(frames):
            if data is None:  # a step logged without an image (sparse log)
                continue
            try:
                with Image.open(io.BytesIO(data)) as img:
                    img.load()
                    sizes.add(img.size)
            except Exception as e:  # Pillow raises several types for broken data
                problems.add("image", f"camera {cam} frame {i} does not decode: {e}")
        if len(sizes) > 1:
            problems.add("image", f"camera {cam} frames have different sizes {sorted(sizes)}")


def _check_steps(raw: RawScan, content: EpisodeContent, problems: _Problems) -> None:
    """One image per camera, one JointStates and one FrameTransforms at each step's time, in whole rounds."""
    header = scanned_header(raw)
    split = split_messages(raw, header)
    n = content.steps
    want = [step_time_ns(content.start_ns, k, content.fps) for k in range(1, n + 1)]
    for topic in (JOINTS_TOPIC, TF_TOPIC):
        times = [m.log_time for m in split.committed if m.topic == topic]
        if times != want:
            problems.add("steps", f"{topic}: {len(times)} messages for {n} steps, or not one per step time")
    allowed = set(want)
    for topic in (f"{CAMERA_TOPIC}{c}" for c in content.cameras):  # at most one image per step (sparse logs: fewer)
        times = [m.log_time for m in split.committed if m.topic == topic]
        if len(set(times)) != len(times) or not set(times) <= allowed or times != sorted(times):
            problems.add("steps", f"{topic}: images not at distinct step times in order")
    for cam in content.cameras:
        if len(content.frames[cam]) != n:
            problems.add("steps", f"camera {cam} has {len(content.frames[cam])} frames for {n} commands")
    _check_step_payloads(split.committed, content, problems)
    _check_markers(content, split.marker_messages, problems)
    if split.pending:
        problems.add("round", f"{len(split.pending)} messages after the last round marker (a half-written round)")


def _check_step_payloads(committed: list[RawMessage], content: EpisodeContent, problems: _Problems) -> None:
    arms = content.ee_poses.shape[1] if content.ee_poses.ndim == 4 else 0
    for m in committed:
        if m.topic == JOINTS_TOPIC:
            names = [j.name for j in JointStates.FromString(m.data).joints]
            if names != content.joint_names:
                problems.add("payload", f"JointStates at {m.log_time} names {names}, expected {content.joint_names}")
        elif m.topic == TF_TOPIC:
            count = len(FrameTransforms.FromString(m.data).transforms)
            if count != arms + len(content.link_names):
                problems.add("payload", f"FrameTransforms at {m.log_time} has {count} transforms")


def _check_markers(content: EpisodeContent, marker_messages: list[RawMessage], problems: _Problems) -> None:
    last = 0
    for i, (marker, msg) in enumerate(zip(content.round_markers, marker_messages, strict=True), start=1):
        steps = marker.get("steps")
        if marker.get("round") != i or not isinstance(steps, int) or steps <= last:
            problems.add("round", f"round marker {i} is {marker}: expected round {i} with steps > {last}")
            continue
        if msg.log_time != step_time_ns(content.start_ns, steps, content.fps):
            problems.add("round", f"round marker {i} is not at the time of step {steps}")
        last = steps
    if last != content.steps:
        problems.add("round", f"last round marker says {last} steps, found {content.steps} commands")


def verify(path: str | Path) -> list[str]:
    """Problems found in an episode log (empty: it is finished, uncorrupted and self-consistent).

    A missing file raises FileNotFoundError and a non-MCAP file EpisodeReadError: those are bad input, not problems.
    """
    p = Path(path)
    raw = scan_stream(p, validate_crcs=True)
    problems = _Problems()
    if raw.error:
        problems.add("read", f"unreadable after {len(raw.messages)} messages: {raw.error}")
    if not is_finished_mcap(p):
        problems.add("read", "not finished: no footer (the writer was killed or never closed it)")
    else:
        _check_summary_crc(p, problems)
        _check_index(p, raw, problems)
    try:
        content = content_from_scan(raw)
    except EpisodeReadError as e:
        problems.add("episode", str(e))
        return list(problems)
    _check_schemas(raw, content.cameras, problems)
    _check_monotonic(raw, problems)
    _check_images(content, problems)
    _check_steps(raw, content, problems)
    return list(problems)


# ---- export -------------------------------------------------------------------------------------------------


def _camera_frames(content: EpisodeContent, cam: str) -> list[tuple[int, np.ndarray]]:
    """(step, decoded frame) of every logged image of a camera; step 0 is the initial observation. A sparse log
    (the closed loop's ``frame_every``) has steps without an image: they are simply absent here."""
    pairs = [(0, content.initial_frames[cam])] if cam in content.initial_frames else []
    return pairs + [(k + 1, f) for k, f in enumerate(content.frames[cam]) if f is not None]


def _held(pairs: list[tuple[int, np.ndarray]], last_step: int) -> list[np.ndarray]:
    """One frame per step from the first logged one to ``last_step``, a step without an image showing the last
    image before it (as Foxglove does), so a video keeps the episode's clock."""
    by_step = dict(pairs)
    out, cur = [], None
    for k in range(pairs[0][0], last_step + 1):
        cur = by_step.get(k, cur)
        out.append(cur)
    return out


def _even(rgb: np.ndarray) -> np.ndarray:
    """yuv420p needs even sizes: repeat the last row/column rather than crop content away."""
    h, w = rgb.shape[:2]
    return np.pad(rgb, ((0, h % 2), (0, w % 2), (0, 0)), mode="edge")


def write_mp4(path: Path, frames: list[np.ndarray], fps: float) -> None:
    """H.264 yuv420p mp4, one video frame per step."""
    rate = Fraction(fps).limit_denominator(1001)
    with av.open(str(path), "w", format="mp4") as container:
        stream = container.add_stream("libx264", rate=rate, options={"crf": "18"})
        first = _even(frames[0])
        stream.width, stream.height = first.shape[1], first.shape[0]
        stream.pix_fmt = "yuv420p"
        for k, rgb in enumerate(frames):
            vf = av.VideoFrame.from_ndarray(np.ascontiguousarray(_even(rgb)), format="rgb24")
            vf.pts, vf.time_base = k, 1 / rate
            for pkt in stream.encode(vf):
                container.mux(pkt)
        for pkt in stream.encode(None):
            container.mux(pkt)


def write_gif(path: Path, frames: list[np.ndarray], fps: float) -> None:
    """Looping GIF (Pillow merges consecutive identical frames, so such a GIF may hold fewer frames)."""
    images = [Image.fromarray(f) for f in frames]
    duration = max(int(round(1000 / fps)), 10)
    images[0].save(path, save_all=True, append_images=images[1:], duration=duration, loop=0)


def export(path: str | Path, out_dir: str | Path, fmt: str = "mp4", frames: bool = False) -> list[Path]:
    """Per camera a video (mp4 or gif) and optionally every frame as ``<camera>/<step:05d>.png``."""
    if fmt not in ("mp4", "gif"):
        raise InspectError(f"--format must be mp4 or gif, got {fmt!r}")
    content = read_episode(path, decode=True)
    out = Path(out_dir)
    targets = {cam: out / f"{cam}.{fmt}" for cam in content.cameras}
    clash = [str(t) for t in targets.values() if t.exists()]
    clash += [str(out / cam) for cam in content.cameras if frames and (out / cam).exists()]
    if clash:
        raise FileExistsError(f"{clash[0]} already exists; refusing to overwrite it")
    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    for cam, target in targets.items():
        pairs = _camera_frames(content, cam)
        if not pairs:
            continue
        (write_mp4 if fmt == "mp4" else write_gif)(target, _held(pairs, content.steps), content.fps)
        written.append(target)
        if frames:
            written += _write_pngs(out / cam, pairs)
    return written


def _write_pngs(folder: Path, pairs: list[tuple[int, np.ndarray]]) -> list[Path]:
    folder.mkdir(parents=True)
    paths = []
    for step, rgb in pairs:
        p = folder / f"{step:05d}.png"
        Image.fromarray(rgb).save(p)
        paths.append(p)
    return paths


# ---- command line -------------------------------------------------------------------------------------------


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``echoarena inspect``."""
    parser.add_argument("path", type=Path, help="episode MCAP file")
    parser.add_argument("--json", action="store_true", help="print the summary (and problems) as JSON")
    verify_group = parser.add_mutually_exclusive_group()
    verify_group.add_argument(
        "--verify", action="store_true", help="check the file's integrity (the default; exit 1 on any problem)"
    )
    verify_group.add_argument("--no-verify", action="store_true", help="only summarise; skip the integrity checks")
    parser.add_argument("--export", type=Path, metavar="DIR", help="write a video per camera into DIR")
    parser.add_argument("--format", choices=("mp4", "gif"), default="mp4", help="video format for --export")
    parser.add_argument("--frames", action="store_true", help="with --export: also every frame as DIR/<cam>/k.png")
    parser.add_argument("--recover", type=Path, metavar="OUT", help="write the whole rounds to a new finished file")


def _print(args: argparse.Namespace, data: dict[str, Any], text: str) -> None:
    print(json.dumps(data, indent=2, default=str) if args.json else text)


def _update_index(src: Path, out: Path, content) -> str | None:
    """If ``src`` is an episode of a service's store (``STORE/episodes/ID.mcap`` beside ``STORE/index.sqlite``) that
    the index still calls running, point the index at the recovered file — unless a service holds the store."""
    from storage.index import EpisodeIndex
    from storage.reconcile import StoreInUseError, StoreLock, record_recovery

    store = src.resolve().parent.parent
    if src.resolve().parent.name != "episodes" or not (store / "index.sqlite").is_file():
        return None
    index = EpisodeIndex(store / "index.sqlite")
    row = index.get(src.stem)
    if row is None or not row.get("path") or Path(row["path"]).resolve() != src.resolve():
        return None
    if row["status"] != "running":
        return f"index: episode {src.stem} is {row['status']} there; left as it is"
    try:
        with StoreLock(store):
            record_recovery(index, src.stem, out.resolve(), content.rounds, content.steps)
    except StoreInUseError as e:
        return f"index not updated: {e} (the service reconciles it when it starts)"
    return f"index: episode {src.stem} is now recovered, at {out.resolve()}"


def _run_recover(args: argparse.Namespace) -> int:
    content = recover(args.path, args.recover)
    problems = verify(args.recover)
    data = {
        "recovered": str(args.recover),
        "rounds": content.rounds,
        "steps": content.steps,
        "dropped_messages": content.dropped_messages,
        "source_complete": content.complete,
        "problems": problems,
    }
    text = f"recovered {content.rounds} rounds, {content.steps} steps into {args.recover}"
    if content.dropped_messages:
        text += f" (dropped {content.dropped_messages} messages of a half-written round)"
    if not problems:
        data["index"] = _update_index(Path(args.path), Path(args.recover), content)
        if data["index"]:
            text += f"\n  {data['index']}"
    text += "".join(f"\n  problem: {p}" for p in problems)
    _print(args, data, text)
    return 1 if problems else 0


def _run_inspect(args: argparse.Namespace) -> int:
    info = summary(args.path)
    problems = [] if args.no_verify else verify(args.path)
    text = format_summary(info)
    if not args.no_verify:
        text += "\nverify: OK" if not problems else f"\nverify: {len(problems)} problem(s)"
        text += "".join(f"\n  - {p}" for p in problems)
    if args.export:
        written = export(args.path, args.export, fmt=args.format, frames=args.frames)
        info["exported"] = [str(p) for p in written]
        text += f"\nexported {len(written)} files to {args.export}"
    _print(args, info | ({} if args.no_verify else {"problems": problems}), text)
    return 1 if problems else 0


def run(args: argparse.Namespace) -> int:
    """Entry point of ``echoarena inspect``; turns every bad-input error into one line and exit code 2."""
    try:
        if args.frames and not args.export:
            raise InspectError("--frames needs --export DIR")
        if args.recover and args.export:
            raise InspectError("--recover and --export are separate runs; export from the recovered file")
        return _run_recover(args) if args.recover else _run_inspect(args)
    except (InspectError, EpisodeReadError, McapError, OSError, ValueError) as e:
        print(f"echoarena inspect: error: {e}", file=sys.stderr)
        return 2
    except Exception as e:  # never a traceback at the user; say what broke in one line
        print(f"echoarena inspect: error: {type(e).__name__}: {e}", file=sys.stderr)
        return 2


def main(argv: list[str] | None = None) -> int:
    """``python -m storage.episode_inspect`` until the CLI wires the subcommand."""
    parser = argparse.ArgumentParser(prog="echoarena inspect", description=__doc__.splitlines()[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())

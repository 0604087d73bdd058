"""LeRobotDataset v3.0 on disk, written and read with pyarrow and PyAV alone (no lerobot dependency).

Layout (what LeRobot's ``LeRobotDataset`` loads; checked against lerobot 0.4.4 by tests/test_lerobot_compat.py)::

    meta/info.json                                  codebase_version "v3.0", fps, features, path templates
    meta/stats.json                                 per-feature min/max/mean/std/count/q01..q99 (images: [3,1,1])
    meta/tasks.parquet                              task string (pandas index) → task_index
    meta/episodes/chunk-XXX/file-XXX.parquet        one row per episode: lengths, file pointers, stats, and ours:
                                                    success, partial_credit, seed, skill, failure_mode, ...
    data/chunk-XXX/file-XXX.parquet                 one row per frame: observation.state, action, indices
    videos/<key>/chunk-XXX/file-XXX.mp4             one stream per camera

v3.0 lets a file hold many episodes; this writer puts **one episode in each file** (the episode's file pointers
say so, as the format allows). That makes every commit append-only: an interrupted generation leaves each finished
episode complete and readable, and resuming never rewrites what is there. Frame ``t`` holds the observation at
``t`` and the joint targets sent right after it; the last frame repeats the final targets (the arm holds).
"""

from __future__ import annotations

import json
import os
import tempfile
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path

import av
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

__all__ = ["EpisodeData", "DatasetWriter", "LeRobotV3Dataset", "DatasetError", "IMAGE_KEY_PREFIX"]

CODEBASE_VERSION = "v3.0"
CHUNKS_SIZE = 1000
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
IMAGE_KEY_PREFIX = "observation.images."
QUANTILES = (1, 10, 50, 90, 99)
TMP_PREFIX = ".echoarena-tmp-"  # files being written; a crash can leave them, the next writer removes them


class DatasetError(ValueError):
    """A folder that is not a readable EchoArena/LeRobot v3.0 dataset, or a part of one that is broken."""


@dataclass
class EpisodeData:
    """One episode in memory: ``images[cam]`` uint8 ``[T, H, W, 3]``, ``state``/``action`` float32 ``[T, D]``."""

    images: dict[str, np.ndarray]
    state: np.ndarray
    action: np.ndarray
    task: str
    extra: dict = field(default_factory=dict)  # per-episode columns: success, partial_credit, seed, ...

    @property
    def length(self) -> int:
        return int(self.state.shape[0])


# -- small pieces ----------------------------------------------------------------------------------------------
def _atomic_write_bytes(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f"{TMP_PREFIX}{path.name}.")
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    os.replace(tmp, path)


def _atomic_parquet(table: pa.Table, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f"{TMP_PREFIX}{path.name}.")
    os.close(fd)
    pq.write_table(table, tmp, compression="snappy")
    os.replace(tmp, path)


def _vector_stats(x: np.ndarray) -> dict[str, list]:
    x = np.asarray(x, dtype=np.float64)
    x = x[:, None] if x.ndim == 1 else x
    out = {"min": x.min(0), "max": x.max(0), "mean": x.mean(0), "std": x.std(0)}
    for q in QUANTILES:
        out[f"q{q:02d}"] = np.quantile(x, q / 100, axis=0)
    out = {k: v.tolist() for k, v in out.items()}
    out["count"] = [int(x.shape[0])]
    return out


def _image_stats(frames: np.ndarray) -> dict[str, list]:
    """Per-channel stats in [0, 1] shaped [3, 1, 1], on a subsample of frames (as LeRobot does)."""
    step = max(1, frames.shape[0] // 50)
    x = (frames[::step].astype(np.float32) / 255.0).transpose(3, 0, 1, 2).reshape(3, -1).astype(np.float64)
    c11 = lambda v: np.asarray(v).reshape(3, 1, 1).tolist()  # noqa: E731
    out = {"min": c11(x.min(1)), "max": c11(x.max(1)), "mean": c11(x.mean(1)), "std": c11(x.std(1))}
    for q in QUANTILES:
        out[f"q{q:02d}"] = c11(np.quantile(x, q / 100, axis=1))
    out["count"] = [int(frames.shape[0])]
    return out


def _aggregate(stats: list[dict]) -> dict:
    """Count-weighted merge of per-episode stats (LeRobot's aggregate_feature_stats; quantiles averaged)."""
    arr = {k: np.stack([np.asarray(s[k], dtype=np.float64) for s in stats]) for k in stats[0]}
    counts = arr["count"].reshape(-1)
    total = counts.sum()
    w = counts.reshape((-1,) + (1,) * (arr["mean"].ndim - 1))
    mean = (arr["mean"] * w).sum(0) / total
    var = ((arr["std"] ** 2 + (arr["mean"] - mean) ** 2) * w).sum(0) / total
    out = {
        "min": arr["min"].min(0).tolist(),
        "max": arr["max"].max(0).tolist(),
        "mean": mean.tolist(),
        "std": np.sqrt(var).tolist(),
        "count": [int(total)],
    }
    for k in stats[0]:
        if k.startswith("q"):
            out[k] = ((arr[k] * w).sum(0) / total).tolist()
    return out


def encode_mp4(path: Path, frames: np.ndarray, fps: int, codec: str = "libx264", crf: int = 18) -> None:
    """RGB frames → H.264 yuv420p mp4, frame ``k`` at pts ``k/fps``, no B-frames, a keyframe every 2 frames."""
    if frames.ndim != 4 or frames.shape[-1] != 3 or frames.dtype != np.uint8:
        raise ValueError(f"frames must be uint8 [T, H, W, 3], got {frames.dtype} {list(frames.shape)}")
    if frames.shape[1] % 2 or frames.shape[2] % 2:
        raise ValueError(f"yuv420p video needs even height and width, got {frames.shape[1]}×{frames.shape[2]}")
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f"{TMP_PREFIX}{path.stem}.", suffix=".mp4")
    os.close(fd)
    with av.open(tmp, "w", format="mp4") as container:
        stream = container.add_stream(codec, rate=fps, options={"g": "2", "crf": str(crf)})
        stream.width, stream.height = frames.shape[2], frames.shape[1]
        stream.pix_fmt = "yuv420p"
        stream.codec_context.max_b_frames = 0
        for k, rgb in enumerate(frames):
            vf = av.VideoFrame.from_ndarray(np.ascontiguousarray(rgb), format="rgb24")
            vf.pts, vf.time_base = k, Fraction(1, fps)
            for pkt in stream.encode(vf):
                container.mux(pkt)
        for pkt in stream.encode(None):
            container.mux(pkt)
    os.replace(tmp, path)


def decode_mp4(path: Path, from_ts: float = 0.0, to_ts: float | None = None, fps: int | None = None) -> np.ndarray:
    """All frames of an mp4 with ``from_ts <= t < to_ts`` as uint8 ``[T, H, W, 3]``; a broken file names itself."""
    try:
        frames = []
        with av.open(str(path)) as c:
            stream = c.streams.video[0]
            for f in c.decode(stream):
                t = float(f.pts * f.time_base) if f.pts is not None else len(frames) / (fps or 1)
                if t + 1e-4 < from_ts or (to_ts is not None and t > to_ts - 1e-4):
                    continue
                frames.append(f.to_ndarray(format="rgb24"))
    except (av.error.FFmpegError, OSError, IndexError) as e:
        raise DatasetError(f"cannot decode video {path}: {e}; regenerate this episode") from e
    if not frames:
        raise DatasetError(f"video {path} has no frames in [{from_ts}, {to_ts}); it is corrupt or truncated")
    return np.stack(frames)


def _tasks_table(tasks: list[str]) -> pa.Table:
    """meta/tasks.parquet as pandas writes it: the task string is the (named-less) index, task_index the column."""
    pandas_meta = {
        "index_columns": ["__index_level_0__"],
        "column_indexes": [
            {
                "name": None,
                "field_name": None,
                "pandas_type": "unicode",
                "numpy_type": "object",
                "metadata": {"encoding": "UTF-8"},
            }
        ],
        "columns": [
            {
                "name": "task_index",
                "field_name": "task_index",
                "pandas_type": "int64",
                "numpy_type": "int64",
                "metadata": None,
            },
            {
                "name": None,
                "field_name": "__index_level_0__",
                "pandas_type": "unicode",
                "numpy_type": "object",
                "metadata": None,
            },
        ],
        "attributes": {},
        "creator": {"library": "pyarrow", "version": pa.__version__},
        "pandas_version": "2.2.3",
    }
    t = pa.table(
        {"task_index": pa.array(range(len(tasks)), pa.int64()), "__index_level_0__": pa.array(tasks, pa.string())}
    )
    return t.replace_schema_metadata({"pandas": json.dumps(pandas_meta)})


def _fsl(a: np.ndarray) -> pa.FixedSizeListArray:
    return pa.FixedSizeListArray.from_arrays(pa.array(a.reshape(-1).astype(np.float32), pa.float32()), a.shape[1])


def _pa_value(v):
    """Extra per-episode values become plain parquet columns: bool, int, float, str (dicts as JSON text)."""
    if isinstance(v, (bool, np.bool_)):
        return pa.bool_(), bool(v)
    if isinstance(v, (int, np.integer)):
        return pa.int64(), int(v)
    if isinstance(v, (float, np.floating)):
        return pa.float64(), float(v)
    if isinstance(v, str):
        return pa.string(), v
    return pa.string(), json.dumps(v)


# -- writing ---------------------------------------------------------------------------------------------------
class DatasetWriter:
    """Create a dataset, or open an existing one to append to it (features must match)."""

    def __init__(
        self,
        root: str | Path,
        *,
        fps: int,
        robot_type: str,
        cameras: tuple[str, ...],
        image_size: tuple[int, int],
        state_names: list[str],
        action_names: list[str],
        codec: str = "libx264",
        crf: int = 18,
    ):
        self.root = Path(root)
        self.fps, self.codec, self.crf = int(fps), codec, crf
        h, w = image_size
        video_info = {
            "video.height": h,
            "video.width": w,
            "video.codec": "h264" if "264" in codec else codec,
            "video.pix_fmt": "yuv420p",
            "video.is_depth_map": False,
            "video.fps": self.fps,
            "video.channels": 3,
            "has_audio": False,
        }
        features = {
            "observation.state": {"dtype": "float32", "shape": [len(state_names)], "names": list(state_names)},
            "action": {"dtype": "float32", "shape": [len(action_names)], "names": list(action_names)},
            **{
                IMAGE_KEY_PREFIX + c: {
                    "dtype": "video",
                    "shape": [h, w, 3],
                    "names": ["height", "width", "channels"],
                    "info": dict(video_info),
                }
                for c in cameras
            },
            "timestamp": {"dtype": "float32", "shape": [1], "names": None},
            "frame_index": {"dtype": "int64", "shape": [1], "names": None},
            "episode_index": {"dtype": "int64", "shape": [1], "names": None},
            "index": {"dtype": "int64", "shape": [1], "names": None},
            "task_index": {"dtype": "int64", "shape": [1], "names": None},
        }
        self.cameras = tuple(cameras)
        self.image_size = (h, w)
        if (self.root / "meta/info.json").exists():
            existing = LeRobotV3Dataset(self.root)
            if existing.info["features"] != features or existing.info["fps"] != self.fps:
                raise DatasetError(
                    f"{self.root} already holds a dataset with other features or fps "
                    f"({sorted(existing.info['features'])} at {existing.info['fps']} fps); write to a new folder"
                )
            self.info = existing.info
            self.tasks = existing.tasks
            self.episodes = existing.episodes
            self._ep_stats = [existing.episode_stats(i) for i in range(len(existing.episodes))]
            self._reconcile()
        else:
            if self.root.exists() and any(self.root.iterdir()):
                raise DatasetError(f"{self.root} exists, is not empty and is not a dataset; choose a new folder")
            self.info = {
                "codebase_version": CODEBASE_VERSION,
                "robot_type": robot_type,
                "total_episodes": 0,
                "total_frames": 0,
                "total_tasks": 0,
                "chunks_size": CHUNKS_SIZE,
                "data_files_size_in_mb": 100,
                "video_files_size_in_mb": 500,
                "fps": self.fps,
                "splits": {"train": "0:0"},
                "data_path": DATA_PATH,
                "video_path": VIDEO_PATH,
                "features": features,
            }
            self.tasks: list[str] = []
            self.episodes: list[dict] = []
            self._ep_stats: list[dict] = []
        self._clean_orphans()

    @property
    def num_episodes(self) -> int:
        return len(self.episodes)

    def _reconcile(self) -> None:
        """Bring dataset-level metadata up to the committed episodes (a crash can land between the two writes)."""
        for r in self.episodes:
            for t in r["tasks"]:
                if t not in self.tasks:
                    self.tasks.append(t)
        totals = {
            "total_episodes": len(self.episodes),
            "total_frames": sum(int(r["length"]) for r in self.episodes),
            "total_tasks": len(self.tasks),
            "splits": {"train": f"0:{len(self.episodes)}"},
        }
        if any(self.info.get(k) != v for k, v in totals.items()):
            self.info.update(totals)
            self._write_dataset_meta()

    def _clean_orphans(self) -> None:
        """Files of an episode whose commit never finished (no metadata row) and temp files are removed."""
        n = len(self.episodes)
        for p in list(self.root.glob(f"**/{TMP_PREFIX}*")):
            if p.is_file():
                p.unlink()
        for pattern in (
            "data/chunk-*/file-*.parquet",
            "videos/*/chunk-*/file-*.mp4",
            "meta/episodes/chunk-*/*.parquet",
        ):
            for p in self.root.glob(pattern):
                idx = int(p.parent.name.split("-")[1]) * CHUNKS_SIZE + int(p.stem.split("-")[1])
                if idx >= n:
                    p.unlink()

    def add_episode(self, ep: EpisodeData) -> int:
        """Commit one episode: data, videos and metadata row, then the dataset-level metadata. Returns its index."""
        T = ep.length
        feats = self.info["features"]
        if ep.action.shape != (T, feats["action"]["shape"][0]):
            raise ValueError(
                f"action: expected shape [{T}, {feats['action']['shape'][0]}], got {list(ep.action.shape)}"
            )
        if ep.state.shape != (T, feats["observation.state"]["shape"][0]):
            raise ValueError(
                f"state: expected [{T}, {feats['observation.state']['shape'][0]}], got {list(ep.state.shape)}"
            )
        for c in self.cameras:
            if c not in ep.images or ep.images[c].shape != (T, *self.image_size, 3):
                got = None if c not in ep.images else list(ep.images[c].shape)
                raise ValueError(
                    f"images[{c!r}]: expected [{T}, {self.image_size[0]}, {self.image_size[1]}, 3], got {got}"
                )
        for name, arr in (("state", ep.state), ("action", ep.action)):
            if not np.isfinite(arr).all():
                raise ValueError(f"{name} contains NaN or inf; refusing to write episode")
        e = len(self.episodes)
        chunk, file = divmod(e, CHUNKS_SIZE)
        if ep.task not in self.tasks:
            self.tasks.append(ep.task)
        task_index = self.tasks.index(ep.task)
        start = self.info["total_frames"]
        ts = (np.arange(T) / self.fps).astype(np.float32)

        table = pa.table(
            {
                "observation.state": _fsl(ep.state),
                "action": _fsl(ep.action),
                "timestamp": pa.array(ts, pa.float32()),
                "frame_index": pa.array(np.arange(T), pa.int64()),
                "episode_index": pa.array(np.full(T, e), pa.int64()),
                "index": pa.array(np.arange(start, start + T), pa.int64()),
                "task_index": pa.array(np.full(T, task_index), pa.int64()),
            }
        )
        _atomic_parquet(table, self.root / DATA_PATH.format(chunk_index=chunk, file_index=file))
        row: dict = {
            "episode_index": e,
            "tasks": [ep.task],
            "length": T,
            "data/chunk_index": chunk,
            "data/file_index": file,
            "dataset_from_index": start,
            "dataset_to_index": start + T,
        }
        stats = {
            "observation.state": _vector_stats(ep.state),
            "action": _vector_stats(ep.action),
            "timestamp": _vector_stats(ts),
            "frame_index": _vector_stats(np.arange(T)),
            "episode_index": _vector_stats(np.full(T, e)),
            "index": _vector_stats(np.arange(start, start + T)),
            "task_index": _vector_stats(np.full(T, task_index)),
        }
        for c in self.cameras:
            key = IMAGE_KEY_PREFIX + c
            encode_mp4(
                self.root / VIDEO_PATH.format(video_key=key, chunk_index=chunk, file_index=file),
                ep.images[c],
                self.fps,
                self.codec,
                self.crf,
            )
            row.update(
                {
                    f"videos/{key}/chunk_index": chunk,
                    f"videos/{key}/file_index": file,
                    f"videos/{key}/from_timestamp": 0.0,
                    f"videos/{key}/to_timestamp": T / self.fps,
                }
            )
            stats[key] = _image_stats(ep.images[c])
        row["meta/episodes/chunk_index"], row["meta/episodes/file_index"] = chunk, file
        cols: dict[str, pa.Array] = {}
        for k, v in row.items():
            if k == "tasks":
                cols[k] = pa.array([v], pa.list_(pa.string()))
            elif "timestamp" in k:
                cols[k] = pa.array([float(v)], pa.float64())
            else:
                cols[k] = pa.array([int(v)], pa.int64())
        for feat, s in stats.items():
            for stat, val in s.items():
                if stat == "count":
                    typ = pa.list_(pa.int64())
                elif feat.startswith(IMAGE_KEY_PREFIX):
                    typ = pa.list_(pa.list_(pa.list_(pa.float64())))
                else:
                    typ = pa.list_(pa.float64())
                cols[f"stats/{feat}/{stat}"] = pa.array([val], typ)
        for k, v in ep.extra.items():
            if k in cols:
                raise ValueError(f"extra column {k!r} collides with a LeRobot column; rename it")
            typ, val = _pa_value(v)
            cols[k] = pa.array([val], typ)
        # The episode's metadata row is the commit point: without it, the files above are orphans.
        _atomic_parquet(pa.table(cols), self.root / EPISODES_PATH.format(chunk_index=chunk, file_index=file))
        row.update({k: v for k, v in ep.extra.items()})
        self.episodes.append(row)
        self._ep_stats.append(stats)
        self.info["total_episodes"] = e + 1
        self.info["total_frames"] = start + T
        self.info["total_tasks"] = len(self.tasks)
        self.info["splits"] = {"train": f"0:{e + 1}"}
        self._write_dataset_meta()
        return e

    def _write_dataset_meta(self) -> None:
        _atomic_parquet(_tasks_table(self.tasks), self.root / "meta/tasks.parquet")
        stats = {k: _aggregate([s[k] for s in self._ep_stats]) for k in self._ep_stats[0]}
        _atomic_write_bytes(self.root / "meta/stats.json", json.dumps(stats, indent=1).encode())
        _atomic_write_bytes(self.root / "meta/info.json", json.dumps(self.info, indent=4).encode())


# -- reading ---------------------------------------------------------------------------------------------------
class LeRobotV3Dataset:
    """Read-side view of a v3.0 dataset (ours or any other v3.0 dataset whose videos PyAV decodes).

    The episode metadata files are the source of truth: a dataset whose info.json lags behind them (a crash
    between two writes) still reads correctly, and the next writer rewrites info.json.
    """

    def __init__(self, root: str | Path):
        self.root = Path(root)
        info_path = self.root / "meta/info.json"
        if not info_path.is_file():
            raise DatasetError(f"{self.root} is not a LeRobot v3.0 dataset: meta/info.json is missing")
        try:
            self.info = json.loads(info_path.read_text())
        except json.JSONDecodeError as e:
            raise DatasetError(f"{info_path} is not valid JSON ({e})") from e
        if self.info.get("codebase_version") != CODEBASE_VERSION:
            raise DatasetError(
                f"{self.root}: codebase_version is {self.info.get('codebase_version')!r}, this reader needs 'v3.0'"
            )
        for k in ("fps", "features", "data_path", "video_path"):
            if k not in self.info:
                raise DatasetError(f"{info_path} lacks the required key {k!r}")
        self.fps = int(self.info["fps"])
        self.video_keys = [k for k, f in self.info["features"].items() if f["dtype"] == "video"]
        self.cameras = [k.removeprefix(IMAGE_KEY_PREFIX) for k in self.video_keys]
        tp = self.root / "meta/tasks.parquet"
        self.tasks: list[str] = []
        if tp.exists():
            t = pq.read_table(tp).to_pydict()
            order = np.argsort(t["task_index"])
            index_col = "__index_level_0__" if "__index_level_0__" in t else "task"
            self.tasks = [t[index_col][i] for i in order]
        files = sorted((self.root / "meta/episodes").glob("chunk-*/file-*.parquet"))
        if not files:
            raise DatasetError(f"{self.root} has no episode metadata under meta/episodes/")
        rows: list[dict] = []
        self._stats_rows: list[dict] = []
        for f in files:
            try:
                tab = pq.read_table(f).to_pylist()
            except (pa.ArrowInvalid, OSError) as e:
                raise DatasetError(f"episode metadata {f} is unreadable ({e})") from e
            for r in tab:
                self._stats_rows.append({k: v for k, v in r.items() if k.startswith("stats/")})
                rows.append({k: v for k, v in r.items() if not k.startswith("stats/")})
        order = np.argsort([r["episode_index"] for r in rows], kind="stable")
        self.episodes = [rows[i] for i in order]
        self._stats_rows = [self._stats_rows[i] for i in order]
        if [r["episode_index"] for r in self.episodes] != list(range(len(self.episodes))):
            raise DatasetError(f"{self.root}: episode indices are not 0..{len(self.episodes) - 1}")

    def __len__(self) -> int:
        return len(self.episodes)

    @property
    def num_frames(self) -> int:
        return sum(int(r["length"]) for r in self.episodes)

    def episode_stats(self, i: int) -> dict:
        out: dict = {}
        for k, v in self._stats_rows[i].items():
            _, feat, stat = k.split("/", 2)
            out.setdefault(feat, {})[stat] = v
        return out

    def _data_table(self, i: int) -> pa.Table:
        r = self.episodes[i]
        path = self.root / self.info["data_path"].format(
            chunk_index=r["data/chunk_index"], file_index=r["data/file_index"]
        )
        try:
            t = pq.read_table(path)
        except (pa.ArrowInvalid, OSError) as e:
            raise DatasetError(f"episode {i}: data file {path} is unreadable ({e})") from e
        ep = t.column("episode_index").to_numpy()
        return t.filter(pa.array(ep == i))

    def arrays(self, i: int) -> dict[str, np.ndarray]:
        """``observation.state``, ``action``, ``timestamp``, ``frame_index`` of episode ``i`` (no video decode)."""
        if not 0 <= i < len(self):
            raise IndexError(f"episode {i} is out of range: the dataset has {len(self)} episodes")
        t = self._data_table(i)
        out = {}
        for k in ("observation.state", "action"):
            col = t.column(k).combine_chunks()
            width = self.info["features"][k]["shape"][0]
            out[k] = col.flatten().to_numpy(zero_copy_only=False).reshape(-1, width).astype(np.float32)
        out["timestamp"] = t.column("timestamp").to_numpy()
        out["frame_index"] = t.column("frame_index").to_numpy()
        if len(out["frame_index"]) != int(self.episodes[i]["length"]):
            raise DatasetError(
                f"episode {i}: data has {len(out['frame_index'])} frames, metadata says {self.episodes[i]['length']}"
            )
        return out

    def video(self, i: int, camera: str) -> np.ndarray:
        """Decoded frames ``[T, H, W, 3]`` of one camera of episode ``i``."""
        key = camera if camera.startswith(IMAGE_KEY_PREFIX) else IMAGE_KEY_PREFIX + camera
        if key not in self.video_keys:
            raise KeyError(f"camera {camera!r} is not in this dataset; it has {self.cameras}")
        r = self.episodes[i]
        path = self.root / self.info["video_path"].format(
            video_key=key, chunk_index=r[f"videos/{key}/chunk_index"], file_index=r[f"videos/{key}/file_index"]
        )
        if not path.is_file():
            raise DatasetError(f"episode {i}: video {path} is missing")
        frames = decode_mp4(path, r[f"videos/{key}/from_timestamp"], r[f"videos/{key}/to_timestamp"], self.fps)
        if len(frames) != int(r["length"]):
            raise DatasetError(
                f"episode {i}: video {path} has {len(frames)} frames, the episode has {r['length']}; "
                "the file is truncated or corrupt"
            )
        return frames

    def episode(self, i: int) -> EpisodeData:
        a = self.arrays(i)
        r = self.episodes[i]
        extra = {
            k: v
            for k, v in r.items()
            if not (
                k.startswith(("videos/", "data/", "meta/", "dataset_")) or k in ("episode_index", "tasks", "length")
            )
        }
        return EpisodeData(
            images={c: self.video(i, c) for c in self.cameras},
            state=a["observation.state"],
            action=a["action"],
            task=r["tasks"][0],
            extra=extra,
        )

    def stats(self) -> dict:
        return json.loads((self.root / "meta/stats.json").read_text())

    @property
    def robot_type(self) -> str | None:
        """The robot the dataset was recorded on (LeRobot's ``info.json`` ``robot_type``), if it says."""
        rt = self.info.get("robot_type")
        return str(rt) if rt else None

    def feature_names(self, key: str) -> list[str] | None:
        """The per-channel names of a vector feature (``features[key].names``: a list, or LeRobot's
        ``{"motors": [...]}``), or None where the dataset gives none."""
        names = (self.info["features"].get(key) or {}).get("names")
        if isinstance(names, dict):
            names = next(iter(names.values()), None)
        return [str(n) for n in names] if isinstance(names, list) else None

    def outcomes(self) -> tuple[list[bool | None], str | None]:
        """Each episode's success and where it was read: the episode metadata's ``success`` (what EchoArena writes),
        else LeRobot's per-frame ``next.success`` (an episode succeeds if any of its frames does); None where the
        dataset records neither."""
        if any("success" in r for r in self.episodes):
            return [None if r.get("success") is None else bool(r["success"]) for r in self.episodes], "episodes"
        if "next.success" not in self.info["features"]:
            return [None] * len(self), None
        out: list[bool | None] = []
        for i in range(len(self)):
            col = self._data_table(i).column("next.success").combine_chunks()
            out.append(bool(np.asarray(col.flatten() if pa.types.is_list(col.type) else col, dtype=bool).any()))
        return out, "next.success"

    def summary(self) -> dict:
        """What ``echoarena data info`` prints: size, robot, cameras, action/state layout, tasks, success rate."""
        feats = self.info["features"]
        outcomes, source = self.outcomes()
        known = [o for o in outcomes if o is not None]

        def layout(key: str) -> dict | None:
            if key not in feats:
                return None
            return {"shape": feats[key]["shape"], "names": self.feature_names(key)}

        return {
            "root": str(self.root),
            "robot_type": self.robot_type,
            "episodes": len(self),
            "frames": self.num_frames,
            "fps": self.fps,
            "cameras": self.cameras,
            "image_size": {c: feats[IMAGE_KEY_PREFIX + c]["shape"][:2] for c in self.cameras},
            "action": layout("action"),
            "state": layout("observation.state"),
            "tasks": self.tasks,
            "success_rate": sum(known) / len(known) if known else None,
            "success_known": len(known),
            "success_from": source,
            "features": {k: f["shape"] for k, f in feats.items()},
        }

"""Latent cache: every frame of a dataset encoded once by the VAE, so DiT training never touches pixels.

A cache file holds, per episode, the scaled latent means ``[T, V, C, h, w]`` (fp16), the task objects' footprint on
the latent grid ``[T, V, h, w]`` (for the DiT's object-weighted loss), the actions, the measured state and the task.
Its name is a hash of the dataset's identity (path, episode count, frame count) and of the VAE's weights, so a new
VAE or a grown dataset gets a new file and a stale one is never read by mistake.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from echoarena.data.lerobot_v3 import LeRobotV3Dataset
from echoarena.twin.colours import shows_twin_objects
from echoarena.wm.vae import FrameCodec

__all__ = ["LatentEpisode", "LatentDataset", "cache_dir", "encode_dataset", "latent_object_mask"]


def cache_dir() -> Path:
    return Path(os.environ.get("ECHOARENA_CACHE", Path.home() / ".cache" / "echoarena")) / "latents"


@dataclass
class LatentEpisode:
    latents: torch.Tensor  # fp16 [T, V, C, h, w]
    actions: np.ndarray  # float32 [T, A]
    state: np.ndarray  # float32 [T, A]
    task: str
    index: int
    objects: torch.Tensor | None = None  # bool [T, V, h, w]: latent cells that hold task-object pixels
    robot: np.ndarray | None = None  # uint8 [T, V, R, h, w]: robot maps ×255 (--robot-maps; cached on their own)


def latent_object_mask(frames: np.ndarray, factor: int) -> torch.Tensor:
    """uint8 frames [T, H, W, 3] → bool [T, H/factor, W/factor]: a latent cell is marked if any of its pixels shows a
    task object (a cube is 4–8 px wide, so it lands in one or two cells of the twin's 12×12 grid)."""
    from echoarena.wm.metrics_image import object_mask

    m = torch.from_numpy(object_mask(frames)).float()[:, None]
    return torch.nn.functional.max_pool2d(m, factor, stride=factor)[:, 0].bool()


def _vae_fingerprint(codec: FrameCodec) -> str:
    """What decides the codec's latents (``latent_fingerprint``: config and encoder weights, not the folder it was
    loaded from, nor the decoder), so the same encoder in another checkout, or under a fine-tuned decoder, reuses
    the cached latents instead of encoding every dataset again (~25 min on 2 cores)."""
    from echoarena.wm.vae.codec import latent_fingerprint

    return latent_fingerprint(codec.vae)


def _dataset_fingerprint(ds: LeRobotV3Dataset) -> str:
    key = {"root": str(Path(ds.root).resolve()), "episodes": len(ds), "frames": ds.num_frames, "cams": ds.cameras}
    return hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:16]


class LatentDataset:
    """The encoded episodes of one dataset, with the camera order the latents' view axis follows."""

    def __init__(self, episodes: list[LatentEpisode], cameras: list[str], robot_type: str, root: str):
        self.episodes, self.cameras, self.robot_type, self.root = episodes, cameras, robot_type, root

    def __len__(self) -> int:
        return len(self.episodes)


def encode_dataset(
    root: str | Path,
    codec: FrameCodec,
    cameras: list[str] | None = None,
    cache: Path | None = None,
    progress: bool = True,
) -> LatentDataset:
    """Encode (or load from the cache) every episode of the dataset at ``root``, views in ``cameras`` order."""
    ds = LeRobotV3Dataset(root)
    cams = list(cameras or ds.cameras)
    missing = [c for c in cams if c not in ds.cameras]
    if missing:
        raise ValueError(f"--data {root}: has cameras {ds.cameras}, the model needs {cams} (missing {missing})")
    cache = cache or cache_dir()
    path = cache / f"{_dataset_fingerprint(ds)}-{_vae_fingerprint(codec)}-{'+'.join(cams)}.pt"
    robot = ds.info.get("robot_type", "")
    if path.is_file():
        blob = torch.load(path, weights_only=False)
        episodes = [LatentEpisode(**e) for e in blob["episodes"]]
        if any(e.objects is None for e in episodes):  # a cache from before the object masks: add them once
            for e in tqdm(episodes, desc=f"objects {Path(root).name}", disable=not progress, dynamic_ncols=True):
                e.objects = torch.stack([latent_object_mask(ds.video(e.index, c), codec.downsample) for c in cams], 1)
            _save(path, episodes)
        return LatentDataset(episodes, cams, robot, str(root))
    episodes = []
    twin = shows_twin_objects(root)  # elsewhere the twin's colour masks would mark whatever is red or blue
    for e in tqdm(range(len(ds)), desc=f"encode {Path(root).name}", disable=not progress, dynamic_ncols=True):
        arrays = ds.arrays(e)
        videos = [ds.video(e, c) for c in cams]
        lat = torch.stack([codec.encode(v) for v in videos], dim=1).to(torch.float16)
        if twin:
            objects = torch.stack([latent_object_mask(v, codec.downsample) for v in videos], dim=1)
        else:
            objects = torch.zeros(lat.shape[0], lat.shape[1], *lat.shape[-2:], dtype=torch.bool)
        a, s = arrays["action"].astype(np.float32), arrays["observation.state"].astype(np.float32)
        for name, v in (("action", a), ("observation.state", s)):
            if not np.isfinite(v).all():
                t = int(np.argwhere(~np.isfinite(v))[0][0])
                raise ValueError(f"--data {root}: episode {e} has a non-finite {name} at frame {t}; regenerate it")
        episodes.append(LatentEpisode(lat, a, s, ds.episodes[e]["tasks"][0], e, objects))
    _save(path, episodes)
    return LatentDataset(episodes, cams, robot, str(root))


def _save(path: Path, episodes: list[LatentEpisode]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    torch.save({"episodes": [{k: v for k, v in e.__dict__.items() if k != "robot"} for e in episodes]}, tmp)
    tmp.replace(path)

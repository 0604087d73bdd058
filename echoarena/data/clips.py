"""16-frame training clips for the world model: 1 conditioning frame + 15 predicted, with the 15 actions between.

Frame ``t+1+i`` of a clip is what the twin showed after the joint targets ``action[t+i]`` were applied for one
control period, so action ``i`` of the clip is the conditioning of predicted frame ``i + 1`` (IRASim's frame-level
conditioning; the conditioning frame itself gets the learned mask embedding).
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from echoarena.data.lerobot_v3 import LeRobotV3Dataset

__all__ = ["Clip", "ClipSampler"]


@dataclass
class Clip:
    frames: dict[str, np.ndarray]  # camera → uint8 [clip_len, H, W, 3]
    actions: np.ndarray  # float32 [clip_len - 1, action_dim]: action i leads to frame i + 1
    state: np.ndarray  # float32 [clip_len, state_dim]: measured state at each frame
    task: str
    episode: int
    start: int


class ClipSampler:
    """Enumerates (episode, start) windows and decodes each episode's videos once (small LRU cache)."""

    def __init__(
        self,
        dataset: LeRobotV3Dataset | str,
        clip_len: int = 16,
        stride: int = 1,
        episodes: list[int] | None = None,
        cache_episodes: int = 8,
    ):
        self.ds = dataset if isinstance(dataset, LeRobotV3Dataset) else LeRobotV3Dataset(dataset)
        if clip_len < 2:
            raise ValueError(f"clip_len must be at least 2 (1 conditioning + predicted frames), got {clip_len}")
        if stride < 1:
            raise ValueError(f"stride must be at least 1, got {stride}")
        self.clip_len, self.stride = clip_len, stride
        eps = list(range(len(self.ds))) if episodes is None else list(episodes)
        self.index = [(e, s) for e in eps for s in range(0, int(self.ds.episodes[e]["length"]) - clip_len + 1, stride)]
        self._cache: OrderedDict[int, tuple[dict, dict]] = OrderedDict()
        self._cache_size = cache_episodes

    def __len__(self) -> int:
        return len(self.index)

    def _episode(self, e: int) -> tuple[dict, dict]:
        if e in self._cache:
            self._cache.move_to_end(e)
            return self._cache[e]
        item = ({c: self.ds.video(e, c) for c in self.ds.cameras}, self.ds.arrays(e))
        self._cache[e] = item
        if len(self._cache) > self._cache_size:
            self._cache.popitem(last=False)
        return item

    def __getitem__(self, i: int) -> Clip:
        e, s = self.index[i]
        videos, arrays = self._episode(e)
        L = self.clip_len
        return Clip(
            frames={c: v[s : s + L] for c, v in videos.items()},
            actions=arrays["action"][s : s + L - 1],
            state=arrays["observation.state"][s : s + L],
            task=self.ds.episodes[e]["tasks"][0],
            episode=e,
            start=s,
        )

    def __iter__(self) -> Iterator[Clip]:
        for i in range(len(self)):
            yield self[i]

    def sample(self, rng: np.random.Generator, n: int) -> list[Clip]:
        """``n`` clips drawn uniformly (with replacement) — grouped by episode so each video decodes once."""
        picks = sorted(rng.integers(len(self), size=n), key=lambda i: self.index[i][0])
        return [self[int(i)] for i in picks]

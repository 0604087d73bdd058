"""The served world models, each behind its ``RoundBatcher``: every round a request asks for runs through here.

Nothing here knows HTTP. The engine counts the rounds and frames it generates and the stateless rollouts in flight;
who else may join a batch (the sessions that are stepping or stepped lately) it asks ``session_peers``, which the
session manager answers.
"""

from __future__ import annotations

import asyncio
from collections import Counter
from collections.abc import Callable
from typing import Any

import anyio.to_thread
import numpy as np

from api.batcher import RoundBatcher
from api.config import ServiceConfig
from echoarena.chunks import ActionChunk

__all__ = ["Engine", "round_timings", "twin_first_frames"]


class Engine:
    """``models``: id → loaded ``WorldModel``; ``default``: the id a request without one gets (the first if None)."""

    def __init__(self, models: dict[str, Any], config: ServiceConfig, default: str | None = None):
        if not models:
            raise ValueError("create_app needs at least one world model")
        default = default or next(iter(models))
        if default not in models:
            raise ValueError(f"default model {default!r} is not among {list(models)}")
        self.models, self.default, self.config = models, default, config
        self.inflight: Counter[str] = Counter()  # stateless rollouts being served, per model
        self.rounds = 0  # world-model rounds generated (a chunk longer than a round counts each)
        self.frames = 0  # frames generated, one per executed action
        # model id, peer window (s) → open sessions of that model that may join a batch; set by the session manager
        self.session_peers: Callable[[str, float], int] = lambda model_id, window: 0
        self.batchers = {
            k: RoundBatcher(m, config.max_batch, config.max_wait_s, peers=lambda k=k: self.peers(k))
            for k, m in models.items()
        }

    def peers(self, model_id: str) -> int:
        """How many requests could share this model's next forward: recent sessions and rollouts in flight."""
        window = max(self.config.peer_idle_s, 3 * self.batchers[model_id].last_round_s)
        return self.session_peers(model_id, window) + self.inflight[model_id]

    async def start(self, model_id: str, frames: dict[str, np.ndarray], joints: np.ndarray, seed: int):
        """An episode's world-model state from its first observation."""
        wm = self.models[model_id]
        return (await anyio.to_thread.run_sync(wm.start, [frames], [joints], [seed]))[0]

    async def round(self, model_id: str, state, chunk: ActionChunk, steps: int):
        """Execute ``chunk`` from ``state`` (advanced in place), batched with whatever else is waiting."""
        fut = self.batchers[model_id].submit(state, chunk, steps, self.config.sampler)
        res = await asyncio.wrap_future(fut)
        self.rounds += int(np.ceil(len(chunk) / self.models[model_id].round_len))
        self.frames += len(chunk)
        return res

    async def stateless_round(self, model_id: str, state, chunk: ActionChunk, steps: int):
        """A round of a rollout no session owns: it counts as a batch peer while it runs."""
        self.inflight[model_id] += 1
        try:
            return await self.round(model_id, state, chunk, steps)
        finally:
            self.inflight[model_id] -= 1

    def link_poses(self, wm, chunk: ActionChunk) -> dict[str, np.ndarray]:
        """Forward kinematics of every link along ``chunk`` (the episode log's transforms): the chunk's own FK pass,
        which its round computed already."""
        return ActionChunk.check(chunk, wm.embodiment).link_poses

    def close(self) -> None:
        for b in self.batchers.values():
            b.close()


def round_timings(res) -> dict[str, float]:
    """A round's timings as floats, with the batch size under ``batch`` (as replies and episode logs carry them)."""
    return {k: float(v) for k, v in res.timings.items() if k != "episodes"} | {"batch": float(res.timings["episodes"])}


def twin_first_frames(wm, task: str, seed: int) -> dict[str, np.ndarray]:
    """The first observation of a twin task's scene, rendered at the model's size and cameras."""
    from echoarena.twin.env import TwinConfig, first_frames

    return first_frames(task, seed, TwinConfig(image_size=tuple(wm.image_size), cameras=tuple(wm.cameras)))

"""A random-walk policy for any robot: the floor a ranking must beat, and a smoke test of a new arena.

It ignores the frames and the instruction, so it needs nothing of the twin (no tasks, cameras or colours): each
chunk wanders from its last commanded joints by a seeded, smoothed random step, kept inside the embodiment's limits
(a joint that starts outside them, as recorded data may, is brought back in).
"""

from __future__ import annotations

import numpy as np

from echoarena import robots
from policies.base import PolicyObservation, PolicySpec

__all__ = ["RandomWalkPolicy", "RANDOM_WALK"]

RANDOM_WALK = "random-walk"  # its name wherever a policy is named (rollout --policy, a leaderboard's policies)


class RandomWalkPolicy:
    """One episode's random walk; ``step`` is the largest per-step move as a fraction of each joint's range."""

    def __init__(
        self,
        embodiment: robots.Embodiment | None = None,
        seed: int = 0,
        step: float = 0.01,
        horizon: int = 15,
        views: tuple[str, ...] = ("side", "wrist"),
    ):
        self.emb = embodiment or robots.get("panda")
        self.seed, self.step = seed, step
        self.spec = PolicySpec(
            family="scripted",
            horizon=horizon,
            views=views,
            embodiment=self.emb.name,
            description="random walk from the last commanded joints (needs no twin)",
        )
        self.reset("")

    def reset(self, instruction: str) -> None:
        self.rng = np.random.default_rng([self.seed, 104729])
        self.velocity = np.zeros(self.emb.action_dim)

    def infer(self, obs: PolicyObservation) -> np.ndarray:
        lo, hi = self.emb.action_bounds()
        span = np.where(np.isfinite(hi - lo), hi - lo, 1.0)
        q = np.clip(np.asarray(obs.state, np.float64), lo, hi)
        out = []
        for _ in range(self.spec.horizon):
            self.velocity = 0.8 * self.velocity + 0.2 * self.rng.uniform(-1, 1, len(q)) * self.step * span
            q = np.clip(q + self.velocity, lo, hi)
            out.append(q.copy())
        return np.stack(out)

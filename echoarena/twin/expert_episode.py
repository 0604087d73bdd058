"""Record one twin episode driven by an expert (or any object with ``act() -> action``) into an EpisodeData.

Shared by dataset generation and the demo so both write episodes the same way: frame ``t`` holds the observation at
``t`` and the action sent right after it; the final frame repeats the last action (the arm holds).
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from echoarena.data.lerobot_v3 import EpisodeData
from echoarena.twin.env import TwinEnv
from echoarena.twin.tasks import Outcome

__all__ = ["Actor", "record_episode"]


class Actor(Protocol):
    def act(self) -> np.ndarray: ...


def record_episode(
    env: TwinEnv, actor: Actor, seed: int, instruction: str | None = None
) -> tuple[EpisodeData, Outcome]:
    """Reset ``env`` to ``seed``, run the task's fixed number of steps, and return the episode and its outcome."""
    obs = env.reset(seed)
    cams = env.config.cameras
    images = {c: [obs.images[c]] for c in cams}
    states, actions = [obs.state], []
    while not env.done:
        act = actor.act()
        obs = env.step(act)
        actions.append(act)
        states.append(obs.state)
        for c in cams:
            images[c].append(obs.images[c])
    actions.append(actions[-1])
    episode = EpisodeData(
        images={c: np.stack(v) for c, v in images.items()},
        state=np.stack(states).astype(np.float32),
        action=np.stack(actions).astype(np.float32),
        task=instruction or env.task.instruction,
    )
    return episode, env.outcome()

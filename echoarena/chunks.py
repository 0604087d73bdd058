"""Action chunks as values: checked once where they enter, and, once executed, everything a step produced.

An ``ActionChunk`` is a joint chunk that has passed ``Embodiment.check_actions``; the twin and the world model take
it as it is, and its forward kinematics (end-effector and link poses, one Pinocchio pass) is computed at most once,
by whoever needs it first. An ``ExecutedChunk`` is what ``arena.run_episodes`` hands its observers after each
environment step: the actions, their poses, the frames with the mask of which were rendered, and the chunk's time.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from echoarena.robots import Embodiment

if TYPE_CHECKING:
    from echoarena.kinematics import Kinematics

__all__ = ["ActionChunk", "ExecutedChunk"]


@dataclass(eq=False)
class ActionChunk:
    """A validated joint chunk ``[T, action_dim]`` (float64) of ``embodiment``; build it with ``check``."""

    actions: np.ndarray
    embodiment: Embodiment
    _poses: tuple[np.ndarray, dict[str, np.ndarray]] | None = field(default=None, repr=False)

    @classmethod
    def check(cls, actions, embodiment: Embodiment, field_name: str = "actions") -> ActionChunk:
        """Validate ``actions`` (shape, finite, joint limits; ``ValueError`` naming ``field_name``) and wrap them."""
        if isinstance(actions, ActionChunk) and actions.embodiment.name == embodiment.name:
            return actions
        return cls(embodiment.check_actions(actions, field_name), embodiment)

    @classmethod
    def recorded(cls, actions, embodiment: Embodiment, field_name: str = "actions") -> ActionChunk:
        """Wrap joint targets a dataset recorded: shape and finiteness are checked, the limits are not (recorded data
        is what happened; ``Embodiment.outside_limits`` reports how far it strays)."""
        return cls(embodiment.check_actions(actions, field_name, limits=False), embodiment)

    def __len__(self) -> int:
        return len(self.actions)

    def head(self, n: int) -> ActionChunk:
        """The first ``n`` actions, still trusted (and their poses, if already computed)."""
        if n >= len(self):
            return self
        poses = None
        if self._poses is not None:
            ee, links = self._poses
            poses = (ee[:n], {k: v[:n] for k, v in links.items()})
        return ActionChunk(self.actions[:n], self.embodiment, poses)

    @property
    def kinematics(self) -> Kinematics:
        from echoarena.kinematics import Kinematics  # Pinocchio: loaded by the first chunk that needs its poses

        return Kinematics.for_embodiment(self.embodiment)

    def _fk(self) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        if self._poses is None:
            self._poses = self.kinematics.poses(self.actions, check=False)
        return self._poses

    @property
    def ee_poses(self) -> np.ndarray:
        """``[T, arms, 4, 4]`` FK end-effector poses of the commanded joints."""
        return self._fk()[0]

    @property
    def link_poses(self) -> dict[str, np.ndarray]:
        """``{link: [T, 4, 4]}`` for every body frame of the URDF (what a 3D viewer draws the arm with)."""
        return self._fk()[1]


@dataclass(frozen=True)
class ExecutedChunk:
    """One chunk as an environment executed it, for the observers of ``run_episodes``."""

    start: int  # steps of the episode before this chunk: its first action is step ``start + 1``
    chunk: ActionChunk
    frames: dict[str, np.ndarray]  # camera → [n_rendered, H, W, 3], the rendered steps' frames in order
    rendered: np.ndarray  # bool [T]: which steps have a frame in ``frames``
    timings: dict[str, float]  # this chunk's policy_s and env_s (its share of a batched step)

    @property
    def actions(self) -> np.ndarray:
        return self.chunk.actions

    @property
    def ee_poses(self) -> np.ndarray:
        return self.chunk.ee_poses

    @property
    def link_poses(self) -> dict[str, np.ndarray]:
        return self.chunk.link_poses

    def __len__(self) -> int:
        return len(self.chunk)

    def frame_list(self, camera: str) -> list[np.ndarray | None]:
        """One entry per step: the frame, or ``None`` where it was not rendered."""
        slot = np.cumsum(self.rendered) - 1
        return [self.frames[camera][slot[t]] if self.rendered[t] else None for t in range(len(self))]

"""Action interfaces: what a world model is conditioned on, computed from the joint chunks every caller sends.

The public API of a world model always takes joint chunks; the interface stored in the checkpoint decides which
features of them condition the frames:

- ``joint``    (EchoArena): the joint targets themselves, gripper value included.
- ``ee_pose``  (Ctrl-World style): the absolute end-effector pose ``g_t`` of each arm from Pinocchio FK, as position
  + 6D rotation (first two columns of R), plus the arm's ``carried`` channels.
- ``ee_delta`` (IRASim style): ``g[t-1]⁻¹ · g[t]`` — the step expressed in the previous end-effector frame — as
  position + 6D rotation, plus the absolute ``carried`` channels. ``g[-1]`` is the pose at the chunk's start joints.

The carried channels are the ones a pose does not determine: the gripper's (its value, or its finger joints), and any
arm joint off the chain to the end-effector frame (a finger nobody declared a gripper), so no commanded channel is
dropped from the conditioning. Models saved before ``carried`` was recorded carry the gripper's channels only.
Task-space interfaces need forward kinematics: a robot without a kinematic model is refused by name.

Features are normalised per channel (mean/std measured on the training data, stored in the checkpoint), so each
channel reaches the action MLP at unit scale whatever its units.

``with_start`` (``echoarena train --state-conditioning``): every frame's features also carry those of the chunk's
*start* — the joints the arm was last commanded to (the episode's first joints at its start), in the interface's own
layout and normalisation. Absolute features alone (``joint``, ``ee_pose``) do not say where the arm is, so a model
must guess it from the picture; with the start beside every target, "hold still" is a target equal to the start
(the difference is one linear map away), and the wrist view of an arm that holds still is told it does not move.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from echoarena.geometry import invert, pose_to_pos_rot6d
from echoarena.kinematics import Kinematics
from echoarena.robots import Embodiment

__all__ = ["INTERFACES", "ActionInterface"]

INTERFACES = ("joint", "ee_pose", "ee_delta")


def _gripper_columns(g: int | slice | None) -> list[int]:
    """An ``arm_slices`` gripper entry as action columns."""
    if g is None:
        return []
    return [g] if isinstance(g, int) else list(range(g.start, g.stop))


@dataclass
class ActionInterface:
    name: str
    embodiment: Embodiment
    mean: np.ndarray | None = None
    std: np.ndarray | None = None

    # per arm, the action columns appended after its pose (None: every channel the pose does not determine)
    carried: list[list[int]] | None = None
    # every frame's features followed by the chunk start's (module docstring); the normalisation is per frame row
    with_start: bool = False

    def __post_init__(self) -> None:
        if self.name not in INTERFACES:
            raise ValueError(f"action interface {self.name!r} is unknown; choose one of {', '.join(INTERFACES)}")
        if self.name != "joint" and not self.embodiment.has_kinematics:
            raise ValueError(
                f"--interface {self.name}: needs end-effector poses, and the robot {self.embodiment.name!r} has no "
                "kinematic model (a URDF or MJCF); pass --embodiment PATH.urdf or PATH.xml, or use --interface joint"
            )
        if self.name != "joint" and self.carried is None:
            self.carried = self._undetermined()

    def _undetermined(self) -> list[list[int]]:
        """Per arm: its gripper's columns and those of its joints that do not move its end-effector frame."""
        out = []
        for k, (arm, sl, g) in enumerate(self.embodiment.arm_slices()):
            cols = [sl.start + i for i, j in enumerate(arm.joints) if not self.kinematics.moves_ee(k, j)]
            out.append(cols + _gripper_columns(g))
        return out

    @property
    def frame_dim(self) -> int:
        """Channels of one command's features (what ``raw_features`` gives per row, and the normalisation's size)."""
        if self.name == "joint":
            return self.embodiment.action_dim
        return sum(9 + len(c) for c in self.carried)

    @property
    def dim(self) -> int:
        """Channels the DiT reads per frame: a command's, and with ``with_start`` the chunk start's after them."""
        return self.frame_dim * (2 if self.with_start else 1)

    @property
    def kinematics(self) -> Kinematics:
        return Kinematics.for_embodiment(self.embodiment)

    def raw_features(
        self, joints: np.ndarray, start: np.ndarray, check: bool = True, poses: np.ndarray | None = None
    ) -> np.ndarray:
        """Joint chunk ``[T, A]`` (starting from joints ``[A]``) → features ``[T, dim]``, not normalised.

        ``poses`` [T+1, arms, 4, 4]: the FK end-effector poses of ``start`` and the chunk where the caller has them
        (the world model's step computes each chunk's once); computed here otherwise."""
        emb = self.embodiment
        a = emb.check_actions(joints, "actions") if check else np.asarray(joints, np.float64)
        s = emb.check_actions(start, "start_joints")[0] if check else np.asarray(start, np.float64).reshape(-1)
        if self.name == "joint":
            return a.astype(np.float32)
        if poses is None:
            poses = self.kinematics.fk_all(np.concatenate([s[None], a]), check=False)  # [T+1, arms, 4, 4]
        cols = []
        for k, carried in enumerate(self.carried):
            g_arm = poses[:, k]
            if self.name == "ee_pose":
                cols.append(pose_to_pos_rot6d(g_arm[1:]))
            else:
                cols.append(pose_to_pos_rot6d(invert(g_arm[:-1]) @ g_arm[1:]))
            cols.append(a[:, carried])
        return np.concatenate(cols, axis=1).astype(np.float32)

    def fit(self, features: np.ndarray) -> ActionInterface:
        """Measure the per-channel normalisation on training features ``[N, dim]``."""
        f = np.asarray(features, np.float64)
        self.mean = f.mean(0).astype(np.float32)
        self.std = np.maximum(f.std(0), 1e-3).astype(np.float32)  # constant channels (e.g. 6D entries) stay finite
        return self

    def normalize(self, features: np.ndarray) -> np.ndarray:
        if self.mean is None or self.std is None:
            raise RuntimeError(f"action interface {self.name!r} has no normalisation; call fit() or load a checkpoint")
        return ((features - self.mean) / self.std).astype(np.float32)

    def start_features(self, start: np.ndarray, pose: np.ndarray | None = None) -> np.ndarray:
        """Raw features ``[frame_dim]`` of the start joints themselves (``pose`` [arms, 4, 4]: their FK, if known):
        the start as a command that holds it (for ``ee_delta`` the identity step)."""
        s = np.asarray(start, np.float64).reshape(1, -1)
        poses = None if pose is None else np.concatenate([pose[None], pose[None]])
        return self.raw_features(s, s[0], check=False, poses=poses)[0]

    def conditioning(self, raw: np.ndarray, start_raw: np.ndarray | None = None) -> np.ndarray:
        """Raw features ``[T, frame_dim]`` → what the DiT reads ``[T, dim]``: normalised, and with ``with_start``
        followed on every row by the normalised ``start_raw`` [frame_dim] (required then)."""
        out = self.normalize(raw)
        if not self.with_start:
            return out
        if start_raw is None:
            raise ValueError(f"the {self.name} interface conditions on the chunk's start: pass its features")
        start = np.broadcast_to(self.normalize(np.asarray(start_raw).reshape(1, -1)), out.shape)
        return np.concatenate([out, start], axis=-1)

    def features(
        self, joints: np.ndarray, start: np.ndarray, check: bool = True, poses: np.ndarray | None = None
    ) -> np.ndarray:
        """Normalised conditioning features ``[T, dim]`` of a joint chunk (``poses``: see ``raw_features``; with
        ``with_start`` its first row is the start's pose)."""
        raw = self.raw_features(joints, start, check=check, poses=poses)
        if not self.with_start:
            return self.normalize(raw)
        return self.conditioning(raw, self.start_features(start, None if poses is None else poses[0]))

    def to_dict(self) -> dict:
        return {
            "name": self.name,
            "dim": self.dim,
            "mean": None if self.mean is None else self.mean.tolist(),
            "std": None if self.std is None else self.std.tolist(),
            "carried": self.carried,
            "with_start": self.with_start,
        }

    @classmethod
    def from_dict(cls, d: dict, embodiment: Embodiment) -> ActionInterface:
        carried = d.get("carried")
        if carried is None and d["name"] != "joint":  # saved before carried was recorded: the gripper's channels
            carried = [_gripper_columns(g) for _, _, g in embodiment.arm_slices()]
        it = cls(d["name"], embodiment, carried=carried, with_start=bool(d.get("with_start", False)))
        if d.get("mean") is not None:
            it.mean, it.std = np.asarray(d["mean"], np.float32), np.asarray(d["std"], np.float32)
        if it.dim != d.get("dim", it.dim):
            raise ValueError(
                f"checkpoint's {d['name']} interface has {d['dim']} channels; {embodiment.name} gives {it.dim}"
            )
        return it

"""Embodiment registry: which robot, which joints, which end-effector frames, which cameras.

An :class:`Embodiment` is the one place that says how an action vector is laid out. The layout is, for each arm in
order (right first): the arm's joint positions in radians (or metres for prismatic joints), then — if the arm has a
gripper — one gripper value in ``[0, 1]`` (0 = closed, 1 = fully open). The gripper value is mapped linearly onto the
URDF's finger joints, so policies, the twin and the world model all see the same scalar.

Built-ins come from example-robot-data's URDFs (Franka Panda, UR5, SO-101, Baxter as the dual-arm example); any other
URDF registers with :func:`register` or :func:`from_urdf`.
"""

from __future__ import annotations

import dataclasses
import os
import sys
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import Literal

import numpy as np

__all__ = [
    "Gripper",
    "Arm",
    "Embodiment",
    "JointLimitError",
    "merge_limit_reports",
    "example_robot_data_dir",
    "register",
    "get",
    "names",
    "from_urdf",
    "is_registered",
]


class JointLimitError(ValueError):
    """An action asks a joint to go where the robot cannot: names the joint, the value, the range and the fix."""


@cache
def example_robot_data_dir() -> Path:
    """Folder holding example-robot-data's ``robots/`` (installed by the ``example-robot-data`` wheel via cmeel).

    ``ECHOARENA_ROBOTS_DIR`` overrides it, for a checkout of example-robot-data elsewhere.
    """
    env = os.environ.get("ECHOARENA_ROBOTS_DIR")
    candidates = [Path(env)] if env else []
    for entry in sys.path:
        candidates.append(Path(entry) / "cmeel.prefix" / "share" / "example-robot-data" / "robots")
    for c in candidates:
        if (c / "panda_description").is_dir():
            return c.resolve()
    raise FileNotFoundError(
        "example-robot-data's robots folder was not found on sys.path; install it with "
        "`pip install example-robot-data` or point ECHOARENA_ROBOTS_DIR at its robots/ folder"
    )


@dataclass(frozen=True)
class Gripper:
    """A gripper driven by one scalar in ``[0, 1]``; each finger joint moves linearly from ``closed`` to ``open``."""

    joints: tuple[str, ...]
    closed: tuple[float, ...]
    open: tuple[float, ...]

    def to_joints(self, value: np.ndarray) -> np.ndarray:
        """Gripper values ``[...]`` → finger joint positions ``[..., len(joints)]``."""
        v = np.asarray(value, dtype=np.float64)[..., None]
        return np.asarray(self.closed) + v * (np.asarray(self.open) - np.asarray(self.closed))

    def from_joints(self, q: np.ndarray) -> np.ndarray:
        """Finger joint positions ``[..., len(joints)]`` → gripper value (mean over fingers), clipped to ``[0, 1]``."""
        q = np.asarray(q, dtype=np.float64)
        span = np.asarray(self.open) - np.asarray(self.closed)
        return np.clip(((q - np.asarray(self.closed)) / span).mean(axis=-1), 0.0, 1.0)


@dataclass(frozen=True)
class Arm:
    """One arm: its joints (in action order), its end-effector frame and its gripper, if any."""

    side: Literal["right", "left"]
    joints: tuple[str, ...]
    ee_frame: str
    gripper: Gripper | None = None

    @property
    def dim(self) -> int:
        return len(self.joints) + (1 if self.gripper else 0)


@dataclass(frozen=True)
class Embodiment:
    """A robot as the arena sees it. ``urdf`` is an absolute path; everything else is plain data."""

    name: str
    urdf: Path
    arms: tuple[Arm, ...]
    cameras: tuple[str, ...] = ()
    control_hz: float = 10.0
    image_size: tuple[int, int] = (96, 96)  # (height, width) per view
    description: str = ""
    # Filled from the URDF on first use: {joint name: (lower, upper)} for every joint the actions touch.
    joint_limits: dict[str, tuple[float, float]] = field(default_factory=dict, compare=False, repr=False)

    def __post_init__(self) -> None:
        if not self.arms:
            raise ValueError(f"embodiment {self.name!r} needs at least one arm")
        sides = [a.side for a in self.arms]
        if len(set(sides)) != len(sides):
            raise ValueError(f"embodiment {self.name!r} lists the arm side {sides} more than once")
        if self.arms[0].side != "right":
            raise ValueError(f"embodiment {self.name!r}: the first arm must be the right arm (VITA/RDT convention)")

    # -- the action layout -------------------------------------------------------------------------------------
    @property
    def dual_arm(self) -> bool:
        return len(self.arms) == 2

    @property
    def action_dim(self) -> int:
        return sum(a.dim for a in self.arms)

    @property
    def action_names(self) -> list[str]:
        out: list[str] = []
        for a in self.arms:
            out += list(a.joints)
            if a.gripper:
                out.append(f"{a.side}_gripper")
        return out

    def arm_slices(self) -> list[tuple[Arm, slice, int | None]]:
        """For each arm: its slice of the action vector and the index of its gripper value (or None)."""
        out, start = [], 0
        for a in self.arms:
            stop = start + a.dim
            out.append((a, slice(start, start + len(a.joints)), stop - 1 if a.gripper else None))
            start = stop
        return out

    def action_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper bound of every action channel (URDF limits; ``[0, 1]`` for grippers)."""
        limits = self.limits()
        lo, hi = [], []
        for a in self.arms:
            for j in a.joints:
                lo.append(limits[j][0])
                hi.append(limits[j][1])
            if a.gripper:
                lo.append(0.0)
                hi.append(1.0)
        return np.array(lo), np.array(hi)

    def limits(self) -> dict[str, tuple[float, float]]:
        if not self.joint_limits:
            from echoarena.urdf import joint_limits as urdf_joint_limits

            self.joint_limits.update(urdf_joint_limits(self.urdf))
        return self.joint_limits

    def check_actions(
        self, actions: np.ndarray, field_name: str = "actions", tol: float = 1e-6, limits: bool = True
    ) -> np.ndarray:
        """Validate a chunk ``[T, action_dim]`` (or one action); returns it as float64 or raises a clear error.
        ``limits=False`` for recorded data: shape and finiteness only (``outside_limits`` reports the rest)."""
        a = np.asarray(actions, dtype=np.float64)
        if a.ndim == 1:
            a = a[None]
        if a.ndim != 2 or a.shape[1] != self.action_dim:
            raise ValueError(
                f"{field_name}: expected shape [T, {self.action_dim}] for {self.name} "
                f"({', '.join(self.action_names)}), got {list(np.shape(actions))}"
            )
        bad = ~np.isfinite(a)
        if bad.any():
            t, k = map(int, np.argwhere(bad)[0])
            raise ValueError(
                f"{field_name}[{t}][{k}] ({self.action_names[k]}) is {a[t, k]}; actions must be finite numbers"
            )
        if not limits:
            return a
        lo, hi = self.action_bounds()
        out = (a < lo - tol) | (a > hi + tol)
        if out.any():
            t, k = map(int, np.argwhere(out)[0])
            raise JointLimitError(
                f"{field_name}[{t}][{k}]: {self.action_names[k]} = {a[t, k]:.4f} is outside its limits "
                f"[{lo[k]:.4f}, {hi[k]:.4f}] on {self.name}; clip the chunk to the limits or check the policy's "
                f"action layout (expected order: {', '.join(self.action_names)})"
            )
        return a

    def outside_limits(self, values: np.ndarray) -> dict:
        """How recorded joint values ``[T, action_dim]`` sit outside the limits: the count, the largest excess, and
        per channel. Recorded data is what happened (an encoder a hair past a limit); limits are a contract on what a
        policy commands, so data is reported, not refused."""
        a = np.asarray(values, dtype=np.float64).reshape(-1, self.action_dim)
        lo, hi = self.action_bounds()
        excess = np.maximum(lo - a, 0.0) + np.maximum(a - hi, 0.0)
        out = excess > 1e-6
        per = {n: int(c) for n, c in zip(self.action_names, out.sum(0), strict=True) if c}
        return {
            "values": int(out.sum()),
            "of": int(a.size),
            "max_excess": float(excess.max(initial=0.0)),
            "by_channel": per,
        }

    def clip_actions(self, actions: np.ndarray) -> np.ndarray:
        lo, hi = self.action_bounds()
        return np.clip(np.asarray(actions, dtype=np.float64), lo, hi)

    def to_dict(self) -> dict:
        """JSON-ready description (for dataset metadata, model configs and the service)."""
        d = dataclasses.asdict(self)
        d.pop("joint_limits")
        d["urdf"] = str(self.urdf)
        d["action_names"] = self.action_names
        lo, hi = self.action_bounds()
        d["action_lower"] = lo.tolist()
        d["action_upper"] = hi.tolist()
        return d

    @classmethod
    def from_dict(cls, d: dict, root: str | Path | None = None) -> Embodiment:
        """The embodiment ``to_dict`` described; a relative ``urdf`` is read from ``root`` (a model folder that
        carries its robot's kinematic file, so the model works where the robot is not registered)."""
        urdf = Path(d["urdf"])
        if not urdf.is_absolute() and root is not None:
            urdf = Path(root) / urdf
        if not urdf.is_file():
            raise FileNotFoundError(f"embodiment {d.get('name')!r}: its kinematic file {urdf} does not exist")
        arms = tuple(
            Arm(
                a["side"],
                tuple(a["joints"]),
                a["ee_frame"],
                None
                if not a.get("gripper")
                else Gripper(*(tuple(a["gripper"][k]) for k in ("joints", "closed", "open"))),
            )
            for a in d["arms"]
        )
        return cls(
            name=d["name"],
            urdf=urdf.resolve(),
            arms=arms,
            cameras=tuple(d.get("cameras", ())),
            control_hz=float(d.get("control_hz", 10.0)),
            image_size=tuple(d.get("image_size", (96, 96))),
            description=d.get("description", ""),
        )


_REGISTRY: dict[str, Embodiment] = {}


def is_registered(e: Embodiment) -> bool:
    """Whether ``e`` is the registry's embodiment of its name (a built-in or a ``register``-ed one), i.e. whether a
    model can name it instead of carrying its description."""
    _ensure_builtins()
    return _REGISTRY.get(e.name) == e


def register(e: Embodiment, *, replace: bool = False) -> Embodiment:
    if e.name in _REGISTRY and not replace:
        raise ValueError(f"an embodiment named {e.name!r} is already registered; pass replace=True to override it")
    if not Path(e.urdf).is_file():
        raise FileNotFoundError(f"embodiment {e.name!r}: URDF {e.urdf} does not exist")
    _REGISTRY[e.name] = e
    return e


def names() -> list[str]:
    _ensure_builtins()
    return sorted(_REGISTRY)


def get(name: str) -> Embodiment:
    """Look up an embodiment by name; a path to a ``.urdf`` file is accepted too (see :func:`from_urdf`)."""
    _ensure_builtins()
    if name in _REGISTRY:
        return _REGISTRY[name]
    if name.endswith(".urdf") and Path(name).is_file():
        return from_urdf(name)
    raise KeyError(f"unknown embodiment {name!r}; known: {', '.join(sorted(_REGISTRY))} (or give a path to a .urdf)")


def from_urdf(
    urdf: str | Path,
    *,
    ee_frame: str | None = None,
    name: str | None = None,
    cameras: tuple[str, ...] = (),
    control_hz: float = 10.0,
) -> Embodiment:
    """A single-arm embodiment from any URDF: every actuated joint is an arm joint; the end effector defaults to the
    last frame of the kinematic tree. Grippers need an explicit :class:`Gripper`, so none is guessed here."""
    from echoarena.urdf import actuated_joints as urdf_actuated_joints
    from echoarena.urdf import last_frame as urdf_last_frame

    urdf = Path(urdf).resolve()
    joints = tuple(urdf_actuated_joints(urdf))
    if not joints:
        raise ValueError(f"{urdf} has no actuated joints")
    frame = ee_frame or urdf_last_frame(urdf)
    return Embodiment(
        name=name or urdf.stem,
        urdf=urdf,
        arms=(Arm("right", joints, frame),),
        cameras=cameras,
        control_hz=control_hz,
        description=f"user URDF {urdf}",
    )


_BUILTINS_LOADED = False


def _ensure_builtins() -> None:
    global _BUILTINS_LOADED
    if _BUILTINS_LOADED:
        return
    _BUILTINS_LOADED = True
    try:
        root = example_robot_data_dir()
    except FileNotFoundError:
        return
    panda_joints = tuple(f"panda_joint{i}" for i in range(1, 8))
    register(
        Embodiment(
            name="panda",
            urdf=root / "panda_description/urdf/panda.urdf",
            arms=(
                Arm(
                    "right",
                    panda_joints,
                    "panda_hand_tcp",
                    Gripper(("panda_finger_joint1", "panda_finger_joint2"), (0.0, 0.0), (0.04, 0.04)),
                ),
            ),
            cameras=("side", "wrist"),
            control_hz=10.0,
            description="Franka Emika Panda with its parallel gripper; the twin's robot (Franka-Real-like views)",
        )
    )
    register(
        Embodiment(
            name="ur5",
            urdf=root / "ur_description/urdf/ur5_robot.urdf",
            arms=(
                Arm(
                    "right",
                    (
                        "shoulder_pan_joint",
                        "shoulder_lift_joint",
                        "elbow_joint",
                        "wrist_1_joint",
                        "wrist_2_joint",
                        "wrist_3_joint",
                    ),
                    "tool0",
                ),
            ),
            cameras=("side", "wrist"),
            description="Universal Robots UR5 (no gripper in the URDF); the VITA real-robot arm",
        )
    )
    register(
        Embodiment(
            name="so101",
            urdf=root / "so_arm_description/urdf/so101.urdf",
            arms=(
                Arm(
                    "right",
                    ("shoulder_pan", "shoulder_lift", "elbow_flex", "wrist_flex", "wrist_roll"),
                    "gripper_frame_link",
                    Gripper(("gripper",), (0.0,), (1.74533,)),
                ),
            ),
            cameras=("front", "wrist"),
            control_hz=30.0,
            description="SO-101 (LeRobot's low-cost arm) with its revolute jaw",
        )
    )
    register(
        Embodiment(
            name="baxter",
            urdf=root / "baxter_description/urdf/baxter.urdf",
            arms=(
                Arm(
                    "right",
                    tuple(f"right_{j}" for j in ("s0", "s1", "e0", "e1", "w0", "w1", "w2")),
                    "right_gripper",
                    Gripper(
                        ("r_gripper_l_finger_joint", "r_gripper_r_finger_joint"), (0.0, 0.0), (0.020833, -0.020833)
                    ),
                ),
                Arm(
                    "left",
                    tuple(f"left_{j}" for j in ("s0", "s1", "e0", "e1", "w0", "w1", "w2")),
                    "left_gripper",
                    Gripper(
                        ("l_gripper_l_finger_joint", "l_gripper_r_finger_joint"), (0.0, 0.0), (0.020833, -0.020833)
                    ),
                ),
            ),
            cameras=("head", "right_wrist", "left_wrist"),
            description="Rethink Baxter: the dual-arm example (two end-effector frames)",
        )
    )


def merge_limit_reports(reports: list[dict]) -> dict:
    """``Embodiment.outside_limits`` of many episodes as one: totals, the largest excess, episodes with any."""
    by: dict[str, int] = {}
    for r in reports:
        for k, v in r["by_channel"].items():
            by[k] = by.get(k, 0) + v
    return {
        "values": sum(r["values"] for r in reports),
        "of": sum(r["of"] for r in reports),
        "episodes": sum(r["values"] > 0 for r in reports),
        "max_excess": max((r["max_excess"] for r in reports), default=0.0),
        "by_channel": by,
    }

"""Embodiment registry: which robot, which joints, which end-effector frames, which cameras.

An :class:`Embodiment` is the one place that says how an action vector is laid out. The layout is, for each arm in
order (right first): the arm's joint positions in radians (or metres for prismatic joints), then — if the arm has a
gripper — one gripper value in ``[0, 1]`` (0 = closed, 1 = fully open). The gripper value is mapped linearly onto the
URDF's finger joints, so policies, the twin and the world model all see the same scalar. A gripper a dataset records
as its finger joints' own positions (``Gripper.channels == "joints"``) keeps one channel per finger joint instead.

Built-ins come from example-robot-data's URDFs (Franka Panda, UR5, SO-101, Baxter as the dual-arm example); any other
URDF or MuJoCo MJCF file describes a robot with :func:`from_file` (or registers with :func:`register`), and a robot
with no kinematic model at all is described from a LeRobot dataset's metadata with :func:`from_dataset`.
"""

from __future__ import annotations

import dataclasses
import json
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
    "from_file",
    "from_dataset",
    "FROM_DATA",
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
    """A gripper driven by one scalar in ``[0, 1]``; each finger joint moves linearly from ``closed`` to ``open``.

    ``channels="joints"``: the action carries the finger joints' own positions instead (one channel per joint, in its
    units and limits), as LeRobot datasets often record a gripper; ``closed``/``open`` then only say which end of each
    joint's range is which, for the open fraction (``openness``)."""

    joints: tuple[str, ...]
    closed: tuple[float, ...]
    open: tuple[float, ...]
    channels: Literal["value", "joints"] = "value"

    def __post_init__(self) -> None:
        if self.channels not in ("value", "joints"):
            raise ValueError(f"gripper channels {self.channels!r}: choose 'value' or 'joints'")

    @property
    def dim(self) -> int:
        """Action channels the gripper takes."""
        return 1 if self.channels == "value" else len(self.joints)

    def to_joints(self, value: np.ndarray) -> np.ndarray:
        """The gripper's action channels (a value ``[...]``, or joints ``[..., len(joints)]``) → finger joint
        positions ``[..., len(joints)]``."""
        if self.channels == "joints":
            return np.asarray(value, dtype=np.float64)
        v = np.asarray(value, dtype=np.float64)[..., None]
        return np.asarray(self.closed) + v * (np.asarray(self.open) - np.asarray(self.closed))

    def openness(self, channels: np.ndarray) -> np.ndarray:
        """The gripper's action channels → how open it is, in ``[0, 1]`` (what EE maps and the unified vector hold)."""
        if self.channels == "joints":
            return self.from_joints(channels)
        return np.clip(np.asarray(channels, dtype=np.float64), 0.0, 1.0)

    def from_openness(self, value: np.ndarray) -> np.ndarray:
        """An open fraction ``[...]`` → the gripper's action channels (the inverse of ``openness``)."""
        v = np.asarray(value, dtype=np.float64)
        if self.channels == "joints":
            return np.asarray(self.closed) + v[..., None] * (np.asarray(self.open) - np.asarray(self.closed))
        return v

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
        return len(self.joints) + (self.gripper.dim if self.gripper else 0)


@dataclass(frozen=True)
class Embodiment:
    """A robot as the arena sees it. ``urdf`` is the absolute path of its kinematic file — a URDF or a MuJoCo MJCF
    ``.xml`` — or None for a robot described only by its joints and limits (no forward kinematics: the ``joint``
    interface only); everything else is plain data."""

    name: str
    urdf: Path | None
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
    def has_kinematics(self) -> bool:
        """Whether a kinematic model (URDF/MJCF) gives end-effector poses, which ee_pose, ee_delta and logs need."""
        return self.urdf is not None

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
            if a.gripper and a.gripper.channels == "joints":
                out += list(a.gripper.joints)
            elif a.gripper:
                out.append(f"{a.side}_gripper")
        return out

    def arm_slices(self) -> list[tuple[Arm, slice, int | slice | None]]:
        """For each arm: its slice of the action vector and where its gripper is: the index of its gripper value, a
        slice for a gripper whose channels are its finger joints, or None."""
        out, start = [], 0
        for a in self.arms:
            stop = start + a.dim
            g: int | slice | None = None
            if a.gripper is not None:
                g = stop - 1 if a.gripper.channels == "value" else slice(start + len(a.joints), stop)
            out.append((a, slice(start, start + len(a.joints)), g))
            start = stop
        return out

    def action_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper bound of every action channel (the file's limits; ``[0, 1]`` for gripper values)."""
        limits = self.limits()
        lo, hi = [], []
        for a in self.arms:
            names = list(a.joints) + (list(a.gripper.joints) if a.gripper and a.gripper.channels == "joints" else [])
            for j in names:
                lo.append(limits[j][0])
                hi.append(limits[j][1])
            if a.gripper and a.gripper.channels == "value":
                lo.append(0.0)
                hi.append(1.0)
        return np.array(lo), np.array(hi)

    def limits(self) -> dict[str, tuple[float, float]]:
        """``{joint: (lower, upper)}``: given (a description), or read from the URDF / MJCF on first use."""
        if not self.joint_limits:
            if self.urdf is None:
                raise ValueError(f"embodiment {self.name!r} has neither a kinematic file nor joint limits")
            if _is_mjcf(self.urdf):
                self.joint_limits.update(_mjcf_limits(self.urdf))
            else:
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
        """JSON-ready description (for dataset metadata, model configs and the service). A robot whose limits a URDF
        does not hold (an MJCF's, read through MuJoCo, or a description's) also lists ``joint_limits`` (None: no
        limit), so a model folder rebuilds it from Pinocchio and the description alone."""
        d = dataclasses.asdict(self)
        d.pop("joint_limits")
        d["urdf"] = None if self.urdf is None else str(self.urdf)
        d["action_names"] = self.action_names
        lo, hi = self.action_bounds()
        d["action_lower"] = lo.tolist()
        d["action_upper"] = hi.tolist()
        if self.urdf is None or _is_mjcf(self.urdf):
            d["joint_limits"] = {
                j: [None if not np.isfinite(v) else float(v) for v in lim] for j, lim in self.limits().items()
            }
        return d

    @classmethod
    def from_dict(cls, d: dict, root: str | Path | None = None) -> Embodiment:
        """The embodiment ``to_dict`` described; a relative ``urdf`` is read from ``root`` (a model folder that
        carries its robot's kinematic file, so the model works where the robot is not registered). Descriptions
        older than gripper ``channels`` are gripper values."""
        urdf = None
        if d.get("urdf") is not None:
            urdf = Path(d["urdf"])
            if not urdf.is_absolute() and root is not None:
                urdf = Path(root) / urdf
            if not urdf.is_file():
                raise FileNotFoundError(f"embodiment {d.get('name')!r}: its kinematic file {urdf} does not exist")
            urdf = urdf.resolve()
        elif not d.get("joint_limits"):
            raise ValueError(f"embodiment {d.get('name')!r}: its description has neither a kinematic file nor limits")
        arms = tuple(
            Arm(
                a["side"],
                tuple(a["joints"]),
                a["ee_frame"],
                None
                if not a.get("gripper")
                else Gripper(
                    *(tuple(a["gripper"][k]) for k in ("joints", "closed", "open")),
                    channels=a["gripper"].get("channels", "value"),
                ),
            )
            for a in d["arms"]
        )
        limits = {
            j: (-np.inf if lo is None else float(lo), np.inf if hi is None else float(hi))
            for j, (lo, hi) in (d.get("joint_limits") or {}).items()
        }
        return cls(
            name=d["name"],
            urdf=urdf,
            joint_limits=limits,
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
    if e.urdf is not None and not Path(e.urdf).is_file():
        raise FileNotFoundError(f"embodiment {e.name!r}: kinematic file {e.urdf} does not exist")
    _REGISTRY[e.name] = e
    return e


def names() -> list[str]:
    _ensure_builtins()
    return sorted(_REGISTRY)


FROM_DATA = "from-data"  # --embodiment's spelling for "describe the robot from the dataset's metadata"
ROBOT_FILES = (".urdf", ".xml")


def get(name: str) -> Embodiment:
    """Look up an embodiment by name; a path to a ``.urdf`` or MJCF ``.xml`` is accepted too (:func:`from_file`)."""
    _ensure_builtins()
    if name in _REGISTRY:
        return _REGISTRY[name]
    if Path(name).suffix.lower() in ROBOT_FILES and Path(name).is_file():
        return from_file(name)
    raise KeyError(
        f"unknown embodiment {name!r}; known: {', '.join(sorted(_REGISTRY))} (or give a path to a .urdf or MJCF "
        f".xml file, or {FROM_DATA} to train from the dataset's joint names and limits)"
    )


def _is_mjcf(path: str | Path) -> bool:
    return Path(path).suffix.lower() == ".xml"


@cache
def _mjcf_limits(path: Path) -> dict[str, tuple[float, float]]:
    """``{joint: (lower, upper)}`` of an MJCF's hinge and slide joints as MuJoCo compiles them (its ``angle`` unit,
    degrees by default, made radians; unlimited: ``±inf``). Not Pinocchio's: its MJCF reader (3.x/4.1) scales slide
    ranges by the degree factor too, so a 0.04 m finger would read 0.0007 m."""
    import mujoco

    try:
        m = mujoco.MjModel.from_xml_path(str(path))
    except Exception as e:  # mujoco raises ValueError with the compiler's message
        raise ValueError(
            f"--embodiment {path}: MuJoCo cannot compile it ({str(e).strip().splitlines()[0]}), and an MJCF robot's "
            "joint limits come from MuJoCo; fix the file (its meshes and includes beside it) and retry"
        ) from e
    out = {}
    for j in range(m.njnt):
        if int(m.jnt_type[j]) in (mujoco.mjtJoint.mjJNT_HINGE, mujoco.mjtJoint.mjJNT_SLIDE):
            lo, hi = m.jnt_range[j] if m.jnt_limited[j] else (-np.inf, np.inf)
            out[mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j)] = (float(lo), float(hi))
    return out


def _split_gripper(
    gripper_joints: str | tuple[str, ...] | list[str] | None,
    names: list[str],
    among: str,
    kind: str,
    no_arm: str,
) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """``names`` split into (arm, gripper) by ``--gripper-joints``, refused by the flag where a gripper name is not
    one of ``names`` (``among`` says whose, ``kind`` what to name) or where no arm would be left (``no_arm``)."""
    grip = _names_list(gripper_joints)
    unknown = [g for g in grip if g not in names]
    if unknown:
        raise ValueError(
            f"--gripper-joints: {', '.join(unknown)} not among {among} ({', '.join(names)}); name {kind} from that list"
        )
    arm = tuple(n for n in names if n not in grip)
    if not arm:
        raise ValueError(f"--gripper-joints: {no_arm}")
    return arm, grip


def _names_list(names: str | tuple[str, ...] | list[str] | None) -> tuple[str, ...]:
    """``"a,b"`` or ``["a", "b"]`` (what the CLI and Python give) → ``("a", "b")``."""
    if not names:
        return ()
    if isinstance(names, str):
        names = names.split(",")
    return tuple(n.strip() for n in names if n.strip())


def from_file(
    path: str | Path,
    *,
    ee_frame: str | None = None,
    gripper_joints: str | tuple[str, ...] | list[str] | None = None,
    gripper_channels: Literal["value", "joints"] = "joints",
    name: str | None = None,
    cameras: tuple[str, ...] = (),
    control_hz: float = 10.0,
) -> Embodiment:
    """A single-arm embodiment from a URDF or a MuJoCo MJCF ``.xml`` (both through Pinocchio).

    The action is the file's 1-DoF joints (URDF: actuated, not mimics; MJCF: hinges and slides) in file order, the
    ``gripper_joints`` moved to the end as the gripper: their own positions (``gripper_channels="joints"``, one
    channel each, as a dataset records them) or one value in ``[0, 1]`` (``"value"``: closed at each joint's lower
    limit, open at its upper). The end effector, unless ``ee_frame`` names one, is the link the (first) gripper joint
    hangs from — the hand — or, without a gripper, the child link of the arm's last joint along the chain; the
    embodiment's ``description`` says which was chosen and why. Errors name the flag (``--embodiment``,
    ``--gripper-joints``, ``--ee-frame``) and the fix."""
    from echoarena.kinematics import default_ee_frame, load_model

    path = Path(path).resolve()
    model = load_model(path)  # refuses a file Pinocchio cannot parse, naming --embodiment
    if _is_mjcf(path):
        joints = [model.names[j] for j in range(1, model.njoints) if model.nqs[j] == 1]
        limits = _mjcf_limits(path)
    else:
        from echoarena.urdf import actuated_joints as urdf_actuated_joints

        joints = list(urdf_actuated_joints(path))
        limits = None
    if not joints:
        raise ValueError(f"--embodiment {path}: has no 1-DoF joints to command")
    arm, grip = _split_gripper(
        gripper_joints,
        joints,
        f"{path.name}'s joints",
        "joints",
        f"leaves no arm joint of {path.name}; name only the finger joints",
    )
    if ee_frame:
        if not model.existFrame(ee_frame):
            links = [f.name for f in model.frames if str(f.type).endswith("BODY")]
            raise ValueError(f"--ee-frame {ee_frame!r} is not a frame of {path.name}; its links: {', '.join(links)}")
        why = "--ee-frame"
    else:
        ee_frame, why = default_ee_frame(model, arm, grip)
    gripper = None
    if grip:
        lim = limits or _urdf_limits(path)
        lo = tuple(float(lim[j][0]) for j in grip)
        hi = tuple(float(lim[j][1]) for j in grip)
        if gripper_channels == "value" and not np.isfinite(lo + hi).all():
            raise ValueError(f"--gripper-joints: {', '.join(grip)} need finite limits to map a [0, 1] gripper value")
        gripper = Gripper(grip, lo, hi, channels=gripper_channels)
    kind = "MJCF" if _is_mjcf(path) else "URDF"
    emb = Embodiment(
        name=name or path.stem,
        urdf=path,
        arms=(Arm("right", arm, ee_frame, gripper),),
        cameras=cameras,
        control_hz=control_hz,
        description=f"user {kind} {path}; end effector {ee_frame} ({why})",
    )
    if limits is not None:
        emb.joint_limits.update(limits)
    return emb


def _urdf_limits(path: Path) -> dict[str, tuple[float, float]]:
    from echoarena.urdf import joint_limits

    return joint_limits(path)


def from_urdf(
    urdf: str | Path,
    *,
    ee_frame: str | None = None,
    name: str | None = None,
    cameras: tuple[str, ...] = (),
    control_hz: float = 10.0,
) -> Embodiment:
    """A single-arm embodiment from any URDF (or MJCF): every actuated joint is an arm joint and no gripper is guessed
    (:func:`from_file` declares one); the end effector defaults as there."""
    return from_file(urdf, ee_frame=ee_frame, name=name, cameras=cameras, control_hz=control_hz)


# Recorded extremes are what the data visited, not what the robot can do: a policy may command a little past them
# (a slightly wider grasp, a joint a hair further), and an arena that aborted such an episode would rank policies by
# how closely they copy the dataset's range. 5% of each channel's range on either side (at least 1e-3, so a
# channel the data never moved still has room) admits that and still refuses a command far outside — a wrong
# layout, wrong units, a policy gone wild.
DATA_LIMIT_MARGIN = 0.05


def from_dataset(
    root: str | Path,
    *,
    gripper_joints: str | tuple[str, ...] | list[str] | None = None,
    name: str | None = None,
    margin: float = DATA_LIMIT_MARGIN,
) -> Embodiment:
    """A robot with no kinematic model, described by a LeRobot v3 dataset's metadata: the action channels' names
    (``features.action.names`` in ``meta/info.json``; ``action_0``… where it names none) and their limits, the
    recorded min/max of ``action`` in ``meta/stats.json`` widened by ``margin`` of the range on each side
    (``DATA_LIMIT_MARGIN`` says why). ``gripper_joints`` name the channels that are the gripper (kept as recorded,
    one channel each). Named after the dataset's ``robot_type``. Only the ``joint`` interface works with it: without
    forward kinematics there is no end-effector pose."""
    from echoarena.data.lerobot_v3 import LeRobotV3Dataset

    ds = LeRobotV3Dataset(root)
    feat = ds.info["features"].get("action") or {}
    width = int((feat.get("shape") or [0])[0])
    names = feat.get("names")
    if isinstance(names, dict):  # LeRobot's older {"motors": [...]} spelling
        names = next(iter(names.values()), None)
    names = [str(n) for n in names] if names else [f"action_{i}" for i in range(width)]
    if not width or len(names) != width or len(set(names)) != width:
        raise ValueError(
            f"--embodiment {FROM_DATA}: {ds.root}/meta/info.json's action feature needs a shape and {width} distinct "
            f"names (has {names}); fix the metadata or pass --embodiment PATH.urdf|PATH.xml"
        )
    stats_path = Path(root) / "meta/stats.json"
    try:
        st = json.loads(stats_path.read_text())["action"]
        lo, hi = np.asarray(st["min"], np.float64).reshape(-1), np.asarray(st["max"], np.float64).reshape(-1)
    except (OSError, KeyError, ValueError, TypeError) as e:
        raise ValueError(
            f"--embodiment {FROM_DATA}: {stats_path} lacks action min/max ({e}); the limits come from there "
            "(LeRobot's writer and `echoarena data` write it)"
        ) from e
    if lo.shape != (width,) or hi.shape != (width,) or not (np.isfinite(lo).all() and np.isfinite(hi).all()):
        raise ValueError(f"--embodiment {FROM_DATA}: {stats_path}'s action min/max are not {width} finite numbers")
    pad = np.maximum(margin * (hi - lo), 1e-3)
    limits = {n: (float(a - p), float(b + p)) for n, a, b, p in zip(names, lo, hi, pad, strict=True)}
    arm, grip = _split_gripper(
        gripper_joints,
        names,
        "the dataset's action names",
        "channels",
        "leaves no arm channel; name only the gripper's channels",
    )
    if list(arm) + list(grip) != names:
        raise ValueError(
            f"--gripper-joints: {', '.join(grip)} must be the last action channel(s) ({', '.join(names)}), as the "
            "action layout puts the gripper after the arm's joints"
        )
    gripper = None
    if grip:
        gripper = Gripper(grip, tuple(limits[g][0] for g in grip), tuple(limits[g][1] for g in grip), "joints")
    emb = Embodiment(
        name=name or ds.robot_type or Path(root).resolve().name,
        urdf=None,
        arms=(Arm("right", arm, "", gripper),),
        cameras=tuple(ds.cameras),
        control_hz=float(ds.fps),
        description=f"described from {Path(root).resolve()}'s metadata (no kinematic model: joint interface only)",
    )
    emb.joint_limits.update(limits)
    return emb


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

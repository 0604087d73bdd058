"""Pinocchio kinematics for an :class:`~echoarena.robots.Embodiment`: batched FK, link poses and an IK solver.

The kinematic file is a URDF or a MuJoCo MJCF ``.xml`` (``load_model`` reads either); a robot described without one
has no kinematics, and asking for them says so.

FK is how the two task-space baselines get their conditioning (``ee_pose``: Ctrl-World style absolute poses,
``ee_delta``: IRASim style ``g[i]⁻¹·g[i+1]``) from the joint chunks policies emit, and how episode logs draw the arm
in Foxglove. IK is what the twin's scripted experts plan with.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin

from echoarena.robots import Embodiment

__all__ = ["Kinematics", "IKResult", "load_model", "default_ee_frame", "frame_id"]

_SHARED: dict[tuple, Kinematics] = {}
_SHARED_LOCK = threading.Lock()


@dataclass
class IKResult:
    q: np.ndarray  # arm joint positions (the arm's slice of the action vector, without the gripper)
    converged: bool
    position_error: float  # metres
    rotation_error: float  # radians
    iterations: int


def load_model(path: str | Path) -> pin.Model:
    """The Pinocchio model of a URDF or (``.xml``) MJCF file; a file Pinocchio cannot parse is one line naming it."""
    path = Path(path)
    try:
        if path.suffix.lower() == ".xml":
            return pin.buildModelFromMJCF(str(path))
        return pin.buildModelFromUrdf(str(path))
    except (RuntimeError, ValueError) as e:
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        kind = "MJCF" if path.suffix.lower() == ".xml" else "URDF"
        raise ValueError(
            f"--embodiment {path}: Pinocchio cannot read it as {kind} ({first}); pass a valid .urdf or MuJoCo .xml"
        ) from e


def frame_id(model: pin.Model, name: str) -> int:
    """The frame called ``name``, the body if a joint shares its name (MJCF often names a body and its joint alike)."""
    if model.existFrame(name, pin.FrameType.BODY):
        return model.getFrameId(name, pin.FrameType.BODY)
    return model.getFrameId(name)


def default_ee_frame(model: pin.Model, arm: tuple[str, ...], gripper: tuple[str, ...] = ()) -> tuple[str, str]:
    """The end-effector frame of a robot whose file does not say, and why: the link the first gripper joint hangs
    from (the hand: what the fingers move against), else the child link of the arm's deepest joint (the last link
    the arm moves; on a tie, the later joint in the file)."""
    frames = model.frames
    if gripper:
        joint = frames[model.getFrameId(gripper[0], pin.FrameType.JOINT)]
        return frames[joint.parentFrame].name, f"the link the gripper joint {gripper[0]} hangs from; --ee-frame sets it"
    depth = {j: len(model.supports[model.getJointId(j)]) for j in arm}
    last = max(arm, key=lambda j: (depth[j], arm.index(j)))
    jf = model.getFrameId(last, pin.FrameType.JOINT)
    child = next(f.name for f in frames if f.type == pin.FrameType.BODY and f.parentFrame == jf)
    return child, f"the child link of the arm's last joint {last}; --ee-frame or --gripper-joints set it"


class Kinematics:
    """Forward and inverse kinematics on the embodiment's URDF. Thread-safe: the Pinocchio model is read-only and
    every thread computes in its own ``data``, so one instance per embodiment serves the whole process."""

    def __init__(self, embodiment: Embodiment):
        if not embodiment.has_kinematics:
            raise ValueError(
                f"embodiment {embodiment.name!r} has no kinematic model (it was described from a dataset's metadata), "
                "so it has no end-effector poses; train with --embodiment PATH.urdf or PATH.xml for them"
            )
        self.embodiment = embodiment
        self.model = load_model(embodiment.urdf)
        self._local = threading.local()
        self._neutral = pin.neutral(self.model)
        self._joint_q: dict[str, int] = {}
        self._joint_v: dict[str, int] = {}
        self._continuous: set[str] = set()
        for jid in range(1, self.model.njoints):
            name = self.model.names[jid]
            self._joint_q[name] = self.model.idx_qs[jid]
            self._joint_v[name] = self.model.idx_vs[jid]
            if self.model.nqs[jid] == 2:
                self._continuous.add(name)
        self._ee_ids = []
        for arm in embodiment.arms:
            missing = [j for j in arm.joints + (arm.gripper.joints if arm.gripper else ()) if j not in self._joint_q]
            if missing:
                raise ValueError(f"embodiment {embodiment.name!r}: joints {missing} are not in {embodiment.urdf}")
            if not self.model.existFrame(arm.ee_frame):
                raise ValueError(f"embodiment {embodiment.name!r}: frame {arm.ee_frame!r} is not in {embodiment.urdf}")
            self._ee_ids.append(frame_id(self.model, arm.ee_frame))
        self.link_names = [f.name for f in self.model.frames if f.type == pin.FrameType.BODY]
        self._link_ids = [frame_id(self.model, n) for n in self.link_names]

    def moves_ee(self, arm: int, joint: str) -> bool:
        """Whether ``joint`` is on the chain from the base to arm ``arm``'s end-effector frame (moves its pose)."""
        jid = self.model.frames[self._ee_ids[arm]].parentJoint
        return self.model.getJointId(joint) in list(self.model.supports[jid])

    @classmethod
    def for_embodiment(cls, embodiment: Embodiment) -> Kinematics:
        """The process's one instance for this embodiment (keyed by name, file and arms: one file may be described
        with other end-effector frames or grippers): parsing a URDF is not free, and the closed loop, the world model,
        the episode logs and the service all ask for the same robot."""
        key = (embodiment.name, str(embodiment.urdf), embodiment.arms)
        with _SHARED_LOCK:
            kin = _SHARED.get(key)
            if kin is None:
                kin = _SHARED[key] = cls(embodiment)
            return kin

    @property
    def data(self) -> pin.Data:
        """This thread's Pinocchio workspace."""
        d = getattr(self._local, "data", None)
        if d is None:
            d = self._local.data = self.model.createData()
        return d

    # -- configuration ----------------------------------------------------------------------------------------
    def _set(self, q: np.ndarray, joint: str, value: float) -> None:
        i = self._joint_q[joint]
        if joint in self._continuous:
            q[i], q[i + 1] = np.cos(value), np.sin(value)
        else:
            q[i] = value

    def configuration(self, action: np.ndarray) -> np.ndarray:
        """One action vector → Pinocchio's full ``q`` (joints the embodiment does not drive stay at neutral)."""
        q = self._neutral.copy()
        for arm, sl, g in self.embodiment.arm_slices():
            for j, v in zip(arm.joints, action[sl], strict=True):
                self._set(q, j, float(v))
            if arm.gripper is not None:
                for j, v in zip(arm.gripper.joints, arm.gripper.to_joints(action[g]), strict=True):
                    self._set(q, j, float(v))
        return q

    def _chunk(self, actions: np.ndarray, check: bool) -> np.ndarray:
        if check:
            return self.embodiment.check_actions(actions)
        a = np.asarray(actions, dtype=np.float64)
        return a[None] if a.ndim == 1 else a

    # -- forward kinematics -----------------------------------------------------------------------------------
    def fk_all(self, actions: np.ndarray, *, check: bool = True) -> np.ndarray:
        """Chunk ``[T, action_dim]`` → end-effector poses ``[T, n_arms, 4, 4]`` in the URDF's base frame."""
        a = self._chunk(actions, check)
        data = self.data
        out = np.empty((a.shape[0], len(self._ee_ids), 4, 4))
        for t in range(a.shape[0]):
            pin.framesForwardKinematics(self.model, data, self.configuration(a[t]))
            for k, fid in enumerate(self._ee_ids):
                out[t, k] = data.oMf[fid].homogeneous
        return out

    def fk(self, actions: np.ndarray, arm: int = 0, *, check: bool = True) -> np.ndarray:
        """Chunk ``[T, action_dim]`` → poses ``[T, 4, 4]`` of one arm's end-effector frame."""
        return self.fk_all(actions, check=check)[:, arm]

    def poses(self, actions: np.ndarray, *, check: bool = True) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """End-effector poses ``[T, n_arms, 4, 4]`` and ``{link: [T, 4, 4]}`` of every body frame, in one FK pass
        (what an episode log records of each executed step)."""
        a = self._chunk(actions, check)
        data = self.data
        ee = np.empty((a.shape[0], len(self._ee_ids), 4, 4))
        links = {n: np.empty((a.shape[0], 4, 4)) for n in self.link_names}
        for t in range(a.shape[0]):
            pin.framesForwardKinematics(self.model, data, self.configuration(a[t]))
            for k, fid in enumerate(self._ee_ids):
                ee[t, k] = data.oMf[fid].homogeneous
            for n, fid in zip(self.link_names, self._link_ids, strict=True):
                links[n][t] = data.oMf[fid].homogeneous
        return ee, links

    def link_poses(self, actions: np.ndarray, links: list[str] | None = None, *, check: bool = True) -> dict:
        """``{link: [T, 4, 4]}`` for every body frame (or the ones named): what a 3D viewer needs to draw the arm."""
        a = self._chunk(actions, check)
        names = links or self.link_names
        ids = []
        for n in names:
            if not self.model.existFrame(n):
                raise ValueError(f"link {n!r} is not a frame of {self.embodiment.urdf}")
            ids.append(frame_id(self.model, n))
        data = self.data
        out = {n: np.empty((a.shape[0], 4, 4)) for n in names}
        for t in range(a.shape[0]):
            pin.framesForwardKinematics(self.model, data, self.configuration(a[t]))
            for n, fid in zip(names, ids, strict=True):
                out[n][t] = data.oMf[fid].homogeneous
        return out

    # -- inverse kinematics -----------------------------------------------------------------------------------
    def ik(
        self,
        target: np.ndarray,
        q0: np.ndarray,
        *,
        arm: int = 0,
        position_only: bool = False,
        rotation_weight: float = 0.5,
        max_iters: int = 200,
        tol_pos: float = 1e-4,
        tol_rot: float = 1e-3,
        damping: float = 1e-3,
    ) -> IKResult:
        """Damped least squares on the end-effector frame, clamped to joint limits, seeded from ``q0``.

        ``target`` is a 4×4 pose; ``q0`` is the arm's joint vector (no gripper). Error is measured in the frame
        itself (``log6(current⁻¹·target)``), which keeps the Jacobian and the error in the same frame.
        """
        emb = self.embodiment
        arm_spec, sl, g = emb.arm_slices()[arm]
        lo_all, hi_all = emb.action_bounds()
        action = np.clip(np.zeros(emb.action_dim), lo_all, hi_all)  # other arms and grippers: any valid value
        lo, hi = lo_all[sl], hi_all[sl]
        q_arm = np.clip(np.asarray(q0, dtype=np.float64).copy(), lo, hi)
        target_se3 = pin.SE3(np.asarray(target[:3, :3]), np.asarray(target[:3, 3]))
        fid = self._ee_ids[arm]
        vcols = [self._joint_v[j] for j in arm_spec.joints]
        w = np.array([1, 1, 1] + [0 if position_only else rotation_weight] * 3, dtype=np.float64)
        pos_err = rot_err = np.inf
        it = 0
        data = self.data
        for it in range(1, max_iters + 1):
            action[sl] = q_arm
            q = self.configuration(action)
            pin.framesForwardKinematics(self.model, data, q)
            current = data.oMf[fid]
            err = pin.log6(current.actInv(target_se3)).vector
            pos_err = float(np.linalg.norm(target_se3.translation - current.translation))
            rot_err = float(np.linalg.norm(err[3:]))
            if pos_err < tol_pos and (position_only or rot_err < tol_rot):
                return IKResult(q_arm, True, pos_err, rot_err, it)
            pin.computeJointJacobians(self.model, data, q)
            J = pin.getFrameJacobian(self.model, data, fid, pin.ReferenceFrame.LOCAL)[:, vcols]
            Jw = J * w[:, None]
            ew = err * w
            dq = Jw.T @ np.linalg.solve(Jw @ Jw.T + damping * np.eye(6), ew)
            step = min(1.0, 0.5 / max(np.abs(dq).max(), 1e-12))  # at most 0.5 rad per iteration
            q_arm = np.clip(q_arm + step * dq, lo, hi)
        return IKResult(q_arm, False, pos_err, rot_err, it)

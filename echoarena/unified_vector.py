"""The unified state/action vector and view padding of the VITA input protocol (VITA's implementation details, §7.5).

Layout (RDT-1B's 128-d vector, which VITA's "unified vector accommodating joint angles and end-effector signals"
matches): for the right arm, joint positions at 0–9, gripper at 10, end-effector xyz at 30–32 and 6D rotation at
33–38; the left arm repeats the same layout at offset 50. A single-arm robot fills the right-arm channel; every
channel the robot lacks is zero and masked out (mask 0).
"""

from __future__ import annotations

import numpy as np

from echoarena.geometry import pose_to_pos_rot6d
from echoarena.robots import Embodiment

__all__ = ["UNIFIED_DIM", "ARM_OFFSET", "to_unified", "from_unified", "pad_views"]

UNIFIED_DIM = 128
ARM_OFFSET = {"right": 0, "left": 50}
JOINTS, GRIPPER, EE_POS, EE_ROT6D = slice(0, 10), 10, slice(30, 33), slice(33, 39)


def to_unified(
    emb: Embodiment, vector: np.ndarray, ee_poses: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Embodiment vectors ``[..., action_dim]`` (+ optional poses ``[..., n_arms, 4, 4]``) → ``(unified, mask)``."""
    v = np.asarray(vector, dtype=np.float64)
    if v.shape[-1] != emb.action_dim:
        raise ValueError(f"vector: last dimension must be {emb.action_dim} for {emb.name}, got {v.shape[-1]}")
    out = np.zeros(v.shape[:-1] + (UNIFIED_DIM,))
    mask = np.zeros(UNIFIED_DIM, dtype=bool)
    for k, (arm, sl, g) in enumerate(emb.arm_slices()):
        base = ARM_OFFSET[arm.side]
        n = len(arm.joints)
        if n > 10:
            raise ValueError(f"{emb.name}: arm {arm.side} has {n} joints; the unified vector holds at most 10")
        out[..., base : base + n] = v[..., sl]
        mask[base : base + n] = True
        if g is not None:  # the unified vector's gripper slot is how open it is
            out[..., base + GRIPPER] = v[..., g] if isinstance(g, int) else arm.gripper.openness(v[..., g])
            mask[base + GRIPPER] = True
        if ee_poses is not None:
            p = pose_to_pos_rot6d(np.asarray(ee_poses)[..., k, :, :])
            out[..., base + 30 : base + 39] = p
            mask[base + 30 : base + 39] = True
    return out, mask


def from_unified(emb: Embodiment, unified: np.ndarray) -> np.ndarray:
    """Read the embodiment's action vector back out of a unified vector (joints and grippers)."""
    u = np.asarray(unified, dtype=np.float64)
    if u.shape[-1] != UNIFIED_DIM:
        raise ValueError(f"unified: last dimension must be {UNIFIED_DIM}, got {u.shape[-1]}")
    out = np.zeros(u.shape[:-1] + (emb.action_dim,))
    for arm, sl, g in emb.arm_slices():
        base = ARM_OFFSET[arm.side]
        out[..., sl] = u[..., base : base + len(arm.joints)]
        if g is not None:
            out[..., g] = arm.gripper.from_openness(u[..., base + GRIPPER])
    return out


def pad_views(
    images: dict[str, np.ndarray], expected: list[str], shape: tuple[int, ...]
) -> tuple[np.ndarray, np.ndarray]:
    """Stack the views a policy expects in its order; a view the robot lacks is zeros with mask False."""
    stack = np.zeros((len(expected),) + tuple(shape), dtype=np.uint8)
    mask = np.zeros(len(expected), dtype=bool)
    for i, name in enumerate(expected):
        if name in images:
            img = np.asarray(images[name])
            if img.shape != tuple(shape):
                raise ValueError(f"images[{name!r}]: expected shape {tuple(shape)}, got {img.shape}")
            stack[i], mask[i] = img, True
    return stack, mask

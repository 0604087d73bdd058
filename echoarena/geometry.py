"""SE(3) helpers on batches of 4×4 homogeneous transforms (numpy).

Why its own module: the three action interfaces (joint, absolute end-effector pose, end-effector delta) and the
episode logs all speak in these representations, and they must agree bit for bit wherever they are computed.

Conventions: quaternions are ``(x, y, z, w)`` (ROS, Foxglove, SciPy); the 6D rotation is the first two *columns* of
``R`` concatenated (Zhou et al. 2019, as in RDT's unified vector: ``[R[:,0], R[:,1]]``).
"""

from __future__ import annotations

import numpy as np

from storage.rotations import as_batch as _as_batch
from storage.rotations import matrix_to_quat, quat_to_matrix

__all__ = [
    "matrix_to_quat",
    "quat_to_matrix",
    "pose_to_pos_quat",
    "pos_quat_to_pose",
    "matrix_to_rot6d",
    "rot6d_to_matrix",
    "pose_to_pos_rot6d",
    "pos_rot6d_to_pose",
    "invert",
    "relative_deltas",
    "compose_deltas",
    "rotation_angle",
]


def _assemble(p: np.ndarray, R: np.ndarray) -> np.ndarray:
    T = np.zeros(p.shape[:-1] + (4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = p
    T[..., 3, 3] = 1.0
    return T


def pose_to_pos_quat(T: np.ndarray) -> np.ndarray:
    """Poses ``[..., 4, 4]`` → ``[..., 7]`` = position (3) + quaternion (x, y, z, w)."""
    T = _as_batch(T, (4, 4))
    return np.concatenate([T[..., :3, 3], matrix_to_quat(T[..., :3, :3])], axis=-1)


def pos_quat_to_pose(v: np.ndarray) -> np.ndarray:
    """``[..., 7]`` position + quaternion → poses ``[..., 4, 4]``."""
    v = _as_batch(v, (7,))
    return _assemble(v[..., :3], quat_to_matrix(v[..., 3:]))


def matrix_to_rot6d(R: np.ndarray) -> np.ndarray:
    """Rotation matrices → 6D representation: first column then second column of ``R``."""
    R = _as_batch(R, (3, 3))
    return np.concatenate([R[..., :, 0], R[..., :, 1]], axis=-1)


def rot6d_to_matrix(r6: np.ndarray) -> np.ndarray:
    """6D representation → rotation matrices by Gram–Schmidt (works for unnormalised network outputs too)."""
    r6 = _as_batch(r6, (6,))
    a, b = r6[..., :3], r6[..., 3:]
    na = np.linalg.norm(a, axis=-1, keepdims=True)
    if np.any(na < 1e-12):
        raise ValueError("6D rotation with a zero first column cannot be orthonormalised")
    x = a / na
    b = b - np.sum(x * b, axis=-1, keepdims=True) * x
    nb = np.linalg.norm(b, axis=-1, keepdims=True)
    if np.any(nb < 1e-12):
        raise ValueError("6D rotation with parallel columns cannot be orthonormalised")
    y = b / nb
    z = np.cross(x, y)
    return np.stack([x, y, z], axis=-1)


def pose_to_pos_rot6d(T: np.ndarray) -> np.ndarray:
    """Poses ``[..., 4, 4]`` → ``[..., 9]`` = position (3) + 6D rotation."""
    T = _as_batch(T, (4, 4))
    return np.concatenate([T[..., :3, 3], matrix_to_rot6d(T[..., :3, :3])], axis=-1)


def pos_rot6d_to_pose(v: np.ndarray) -> np.ndarray:
    """``[..., 9]`` position + 6D rotation → poses ``[..., 4, 4]``."""
    v = _as_batch(v, (9,))
    return _assemble(v[..., :3], rot6d_to_matrix(v[..., 3:]))


def invert(T: np.ndarray) -> np.ndarray:
    """Inverse of rigid transforms without a general matrix inverse: ``[Rᵀ, -Rᵀp]``."""
    T = _as_batch(T, (4, 4))
    Rt = np.swapaxes(T[..., :3, :3], -1, -2)
    return _assemble(-np.einsum("...ij,...j->...i", Rt, T[..., :3, 3]), Rt)


def relative_deltas(T: np.ndarray) -> np.ndarray:
    """IRASim-style deltas of a pose sequence ``[N, 4, 4]``: ``Δg[i] = g[i]⁻¹ · g[i+1]``, shape ``[N-1, 4, 4]``.

    Each delta is expressed in the frame of the earlier pose (the "previous end-effector frame" of RT-1/Bridge).
    """
    T = _as_batch(T, (4, 4))
    if T.ndim < 3 or T.shape[-3] < 2:
        raise ValueError(f"need at least two poses along axis -3 to form deltas, got shape {T.shape}")
    return invert(T[..., :-1, :, :]) @ T[..., 1:, :, :]


def compose_deltas(start: np.ndarray, deltas: np.ndarray) -> np.ndarray:
    """Inverse of :func:`relative_deltas`: ``g[0] = start``, ``g[i+1] = g[i] · Δg[i]``; returns ``[N+1, 4, 4]``."""
    start = _as_batch(start, (4, 4))
    deltas = _as_batch(deltas, (4, 4))
    out = [start]
    for i in range(deltas.shape[-3]):
        out.append(out[-1] @ deltas[..., i, :, :])
    return np.stack(out, axis=-3)


def rotation_angle(R: np.ndarray) -> np.ndarray:
    """Geodesic angle (rad) of rotation matrices, robust near 0 and π."""
    R = _as_batch(R, (3, 3))
    c = np.clip((np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0, -1.0, 1.0)
    s = (
        np.linalg.norm(
            np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1),
            axis=-1,
        )
        / 2.0
    )
    return np.arctan2(s, c)

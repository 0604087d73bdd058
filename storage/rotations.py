"""Rotation matrices ↔ unit quaternions (x, y, z, w), batched: the one conversion that forward kinematics
(``echoarena.geometry``) and the episode logs' Foxglove poses (``storage.episode_log``) share. It lives with the
storage layer, which depends on nothing else in the project, so both can import it."""

from __future__ import annotations

import math

import numpy as np

__all__ = ["as_batch", "matrix_to_quat", "quat_to_matrix"]


def as_batch(T: np.ndarray, tail: tuple[int, ...]) -> np.ndarray:
    """``T`` as float64, refused by shape unless it ends in ``tail`` (any leading batch axes)."""
    T = np.asarray(T, dtype=np.float64)
    if T.shape[-len(tail) :] != tail:
        raise ValueError(f"expected an array ending in shape {tail}, got {T.shape}")
    return T


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """Rotation matrices ``[..., 3, 3]`` → unit quaternions ``[..., 4]`` (x, y, z, w), w ≥ 0.

    Shepperd's method: pick the largest of the four squared components so the division is well conditioned.
    """
    R = as_batch(R, (3, 3))
    m = R.reshape(-1, 3, 3)
    q = np.empty((m.shape[0], 4))
    for i, r in enumerate(m):
        trace = r[0, 0] + r[1, 1] + r[2, 2]
        diag = (r[0, 0], r[1, 1], r[2, 2])
        if trace >= max(diag):
            s = 2.0 * math.sqrt(max(1.0 + trace, 0.0))  # s = 4w
            v = np.array([(r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s, s / 4.0])
        elif diag[0] == max(diag):
            s = 2.0 * math.sqrt(max(1.0 + r[0, 0] - r[1, 1] - r[2, 2], 0.0))  # s = 4x
            v = np.array([s / 4.0, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s, (r[2, 1] - r[1, 2]) / s])
        elif diag[1] == max(diag):
            s = 2.0 * math.sqrt(max(1.0 - r[0, 0] + r[1, 1] - r[2, 2], 0.0))  # s = 4y
            v = np.array([(r[0, 1] + r[1, 0]) / s, s / 4.0, (r[1, 2] + r[2, 1]) / s, (r[0, 2] - r[2, 0]) / s])
        else:
            s = 2.0 * math.sqrt(max(1.0 - r[0, 0] - r[1, 1] + r[2, 2], 0.0))  # s = 4z
            v = np.array([(r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, s / 4.0, (r[1, 0] - r[0, 1]) / s])
        v = v / np.linalg.norm(v)
        q[i] = -v if v[3] < 0 else v
    return q.reshape(R.shape[:-2] + (4,))


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Quaternions ``[..., 4]`` (x, y, z, w; normalised here) → rotation matrices ``[..., 3, 3]``."""
    q = as_batch(q, (4,))
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(norm < 1e-12):
        raise ValueError("quaternion of zero norm cannot be turned into a rotation")
    x, y, z, w = np.moveaxis(q / norm, -1, 0)
    R = np.stack(
        [
            1 - 2 * (y * y + z * z),
            2 * (x * y - z * w),
            2 * (x * z + y * w),
            2 * (x * y + z * w),
            1 - 2 * (x * x + z * z),
            2 * (y * z - x * w),
            2 * (x * z - y * w),
            2 * (y * z + x * w),
            1 - 2 * (x * x + y * y),
        ],
        axis=-1,
    )
    return R.reshape(q.shape[:-1] + (3, 3))

"""End-effector maps: the commanded tool-centre point drawn into each calibrated view, a per-frame image input.

Why: a joint vector tells the DiT where the arm goes only through a mapping it must learn from a few thousand steps;
EnerVerse-AC conditions its video model on the end effector projected into the image instead, so "where the
gripper will be in this frame" is read off at the right token. With Pinocchio FK and the cameras' calibration (the
twin's from its scene, ``echoarena.twin.calibration``) this is cheap.

Each calibrated view gets ``CHANNELS`` maps at latent resolution per frame, Gaussian blobs (σ = one latent cell):
0. at the projected tool-centre point of each arm;
1. at the projection of the point on the table below it (z = 0), which fixes the height a single view leaves open;
2. channel 0 scaled by the gripper value (1 open, 0 closed), so a grasp shows as the blob fading.
Views without calibration (a wrist camera moves with the hand) get zeros.
"""

from __future__ import annotations

import numpy as np

from echoarena.kinematics import Kinematics
from echoarena.robots import Embodiment
from echoarena.twin.calibration import project

__all__ = ["CHANNELS", "EEMapper"]

CHANNELS = 3


class EEMapper:
    """Joint targets → maps [T, V, CHANNELS, h, w] for the views ``cameras`` (in model order)."""

    channels = CHANNELS

    def __init__(
        self,
        embodiment: Embodiment,
        calibration: dict[str, dict],
        cameras: list[str],
        image_size: tuple[int, int],
        latent_size: tuple[int, int],
        kinematics: Kinematics | None = None,
    ):
        if not any(c in calibration for c in cameras):
            raise ValueError(
                f"--ee-maps: none of the views {cameras} has a camera calibration (calibrated: "
                f"{sorted(calibration) or 'none'}); end-effector maps need at least one fixed, calibrated camera"
            )
        self.embodiment, self.calibration, self.cameras = embodiment, calibration, list(cameras)
        self.kin = kinematics or Kinematics.for_embodiment(embodiment)
        H, W = image_size
        h, w = latent_size
        self.scale = np.array([w / W, h / H])  # pixels → latent cells
        self.h, self.w = h, w
        self.grid_y, self.grid_x = np.mgrid[0:h, 0:w].astype(np.float32) + 0.5

    def _blob(self, uv: np.ndarray, front: np.ndarray, weight: np.ndarray) -> np.ndarray:
        """Sum of unit Gaussians at latent coordinates ``uv`` [N, 2] → [h, w]."""
        out = np.zeros((self.h, self.w), np.float32)
        for (u, v), f, wt in zip(uv, front, weight, strict=True):
            if f and wt > 0:
                out += wt * np.exp(-0.5 * ((self.grid_x - u) ** 2 + (self.grid_y - v) ** 2))
        return out

    def maps(self, joints: np.ndarray, poses: np.ndarray | None = None) -> np.ndarray:
        """``joints`` [T, A] (commanded targets, grippers included) → float32 [T, V, CHANNELS, h, w]; ``poses``
        [T, arms, 4, 4], their FK end-effector poses, where the caller has them."""
        joints = np.asarray(joints, np.float64)
        if poses is None:
            poses = self.kin.fk_all(joints, check=False)  # [T, arms, 4, 4]
        T, n_arms = poses.shape[:2]
        tcp = poses[:, :, :3, 3].reshape(-1, 3)
        floor = tcp.copy()
        floor[:, 2] = 0.0
        grip = np.ones((T, n_arms))
        for k, (arm, _, g) in enumerate(self.embodiment.arm_slices()):
            if g is not None:
                grip[:, k] = arm.gripper.openness(joints[:, g])
        out = np.zeros((T, len(self.cameras), CHANNELS, self.h, self.w), np.float32)
        for v, cam in enumerate(self.cameras):
            cal = self.calibration.get(cam)
            if cal is None:
                continue
            uv_t, f_t = project(cal, tcp)
            uv_f, f_f = project(cal, floor)
            uv_t, uv_f = (uv_t * self.scale).reshape(T, n_arms, 2), (uv_f * self.scale).reshape(T, n_arms, 2)
            f_t, f_f = f_t.reshape(T, n_arms), f_f.reshape(T, n_arms)
            ones = np.ones(n_arms)
            for t in range(T):
                out[t, v, 0] = self._blob(uv_t[t], f_t[t], ones)
                out[t, v, 1] = self._blob(uv_f[t], f_f[t], ones)
                out[t, v, 2] = self._blob(uv_t[t], f_t[t], grip[t])
        return out

    def to_dict(self) -> dict:
        return {"calibration": self.calibration, "channels": CHANNELS}

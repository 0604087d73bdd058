"""Reprojected context: the round's conditioning frame warped, through the table plane, into the camera pose of each
predicted frame, for the views whose camera rides on the arm (the twin's wrist camera).

Why: measured per view (``echoarena fidelity``'s rows, the long run's step-1401 export, held-out episodes), the side
view keeps its objects at the codec's ceiling through the first round (object IoU 0.91) while the wrist view loses
them as soon as the hand moves (0.49 at step 1, 0.03–0.33 after, ceiling 0.8–0.9). A camera on the hand sees the
table from a new pose every frame; where a cube on the table lands in the next frame is geometry (forward kinematics,
the camera's mount on the hand, its intrinsics), which the DiT otherwise has to learn from joint vectors alone. The
plane-induced warp puts every table point's features where that point will be seen, so the DiT can copy them there
(as camera-controlled video models condition on the source view warped or reprojected into the target pose).

For every predicted frame and mounted view, the DiT reads ``CHANNELS_PER_LATENT + 1`` extra channels at latent
resolution: the conditioning latent sampled at the cell's reprojection (bilinear), and how much of the cell's sample
fell inside the conditioning frame (0 where its ray misses the table, leaves that frame or points away from it).
Only the plane z = 0 (the table top) is modelled: what stands above it lands a little off (parallax), and the arm
and what it carries move with the camera; the DiT corrects both from the frames it sees. Fixed views and the
context frames get no grid (zeros): a fixed camera's conditioning latent is already in place for temporal attention.

Mounts: ``{camera: {"K": 3×3 intrinsics in pixels, "T_ee_cam": 4×4 camera pose in the end-effector frame (OpenCV
axes: x right, y down, z forward), "arm": index of the arm it rides on}}``; the twin reads its own from the MuJoCo
scene (``echoarena.twin.calibration.twin_mounts``), a dataset from ``meta/camera_calibration.json``
(``echoarena.twin.calibration.dataset_mounts``).
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from echoarena.kinematics import Kinematics
from echoarena.robots import Embodiment

__all__ = ["Reprojector", "warp_latent", "OUTSIDE"]

OUTSIDE = 2.0  # a grid coordinate outside [-1, 1]: grid_sample's zero padding gives 0 there


class Reprojector:
    """(start joints, a round's joint targets) → sampling grids [T, V, h, w, 2] into the conditioning frame, for the
    views ``cameras`` (model order); only the mounted ones get a grid, the others are all ``OUTSIDE``."""

    def __init__(
        self,
        embodiment: Embodiment,
        mounts: dict[str, dict],
        cameras: list[str],
        image_size: tuple[int, int],
        latent_size: tuple[int, int],
        kinematics: Kinematics | None = None,
    ):
        if not any(c in mounts for c in cameras):
            raise ValueError(
                f"--reproject: none of the views {cameras} is a camera on the arm with a known mount (mounted: "
                f"{sorted(mounts) or 'none'}); add its 'K' and 'T_ee_cam' to the dataset's meta/camera_calibration.json"
            )
        self.embodiment, self.mounts, self.cameras = embodiment, mounts, list(cameras)
        self.kin = kinematics or Kinematics.for_embodiment(embodiment)
        H, W = image_size
        h, w = latent_size
        self.H, self.W, self.h, self.w = H, W, h, w
        gy, gx = np.mgrid[0:h, 0:w].astype(np.float64) + 0.5
        # each latent cell's centre in pixels, as homogeneous image points [h*w, 3]
        self.pix = np.stack([gx.ravel() * W / w, gy.ravel() * H / h, np.ones(h * w)], axis=1)

    def _camera_poses(self, poses: np.ndarray, cam: str) -> np.ndarray:
        """End-effector poses [N, arms, 4, 4] (base frame) → the mounted camera's poses in the base frame [N, 4, 4]."""
        m = self.mounts[cam]
        return poses[:, int(m.get("arm", 0))] @ np.asarray(m["T_ee_cam"], np.float64)

    def grids(self, start: np.ndarray, joints: np.ndarray, poses: np.ndarray | None = None) -> np.ndarray:
        """``start`` [A]: the joints the conditioning frame was seen from; ``joints`` [T, A]: the targets commanded
        for the T predicted frames (``poses`` [T + 1, arms, 4, 4]: their FK poses, the start's first, where the
        caller has them) → float32 [T, V, h, w, 2] grid_sample coordinates (x, y in [-1, 1], align_corners=False)."""
        joints = np.asarray(joints, np.float64)
        T = len(joints)
        if poses is None:
            poses = self.kin.fk_all(np.concatenate([np.asarray(start, np.float64)[None], joints]), check=False)
        out = np.full((T, len(self.cameras), self.h, self.w, 2), OUTSIDE, np.float32)
        for v, cam in enumerate(self.cameras):
            if cam not in self.mounts:
                continue
            K = np.asarray(self.mounts[cam]["K"], np.float64)
            cams = self._camera_poses(poses, cam)  # [T + 1, 4, 4] camera → base
            rays = self.pix @ np.linalg.inv(K).T  # [P, 3] in camera axes, z = 1
            to_cond = np.linalg.inv(cams[0])  # base → the conditioning frame's camera
            for t in range(T):
                R, o = cams[t + 1][:3, :3], cams[t + 1][:3, 3]
                d = rays @ R.T  # directions in the base frame
                with np.errstate(divide="ignore", invalid="ignore"):
                    s = -o[2] / d[:, 2]  # where each ray meets z = 0
                hit = np.isfinite(s) & (s > 0)
                X = o + np.where(hit, s, 0.0)[:, None] * d
                p = X @ to_cond[:3, :3].T + to_cond[:3, 3]
                front = hit & (p[:, 2] > 1e-6)
                uv = (p[:, :2] / np.where(front, p[:, 2], 1.0)[:, None]) @ K[:2, :2].T + K[:2, 2]
                g = np.stack([2.0 * uv[:, 0] / self.W - 1.0, 2.0 * uv[:, 1] / self.H - 1.0], axis=1)
                g[~front] = OUTSIDE
                out[t, v] = np.clip(g, -OUTSIDE, OUTSIDE).reshape(self.h, self.w, 2)
        return out

    def to_dict(self) -> dict:
        return {"mounts": self.mounts}


def warp_latent(cond: torch.Tensor, grids: torch.Tensor) -> torch.Tensor:
    """``cond`` [B, V, C, h, w] (the conditioning latent), ``grids`` [B, F, V, h, w, 2] → [B, F, V, C + 1, h, w]:
    the latent sampled at each frame's grid, and the in-frame share of each sample (the validity channel)."""
    B, V, C, h, w = cond.shape
    Fr = grids.shape[1]
    g = grids.to(cond.dtype).permute(0, 2, 1, 3, 4, 5).reshape(B * V, Fr * h, w, 2)
    src = torch.cat([cond, torch.ones_like(cond[:, :, :1])], dim=2).reshape(B * V, C + 1, h, w)
    out = F.grid_sample(src, g, mode="bilinear", padding_mode="zeros", align_corners=False)  # [B*V, C+1, F*h, w]
    return out.reshape(B, V, C + 1, Fr, h, w).permute(0, 3, 1, 2, 4, 5)

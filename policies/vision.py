"""Pixel-level perception for the scripted reference policies: colour segmentation and calibrated back-projection.

The reference policies must look at pixels, never at simulator state, so that they behave the same on twin frames
and on world-model frames. They know what a lab would know: the objects' colours, the cameras' intrinsics and where
each camera sits (the wrist camera's mount on the hand, found once by calibration — here read from the twin's
model description), and the robot's own joints.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from echoarena.twin.colours import COLOURS, colour_mask, rgb_to_hsv

__all__ = ["COLOURS", "Blob", "CameraModel", "colour_mask", "find_blob", "rgb_to_hsv", "wrist_camera"]


@dataclass
class Blob:
    u: float  # column of the centroid (pixels)
    v: float  # row of the centroid
    pixels: int
    angle: float  # orientation of the blob's major axis in the image (rad), from second moments


def find_blob(img: np.ndarray, name: str, ignore: np.ndarray | None = None, min_pixels: int = 3) -> Blob | None:
    """The largest connected region of the object's colour, or None if fewer than ``min_pixels`` pixels show."""
    m = colour_mask(img, name, ignore)
    if m.sum() < min_pixels:
        return None
    # Connected components by flood fill (4-neighbour); images are small.
    labels = np.zeros(m.shape, np.int32)
    best, best_n, lab = None, 0, 0
    H, W = m.shape
    for y0, x0 in zip(*np.nonzero(m), strict=True):
        if labels[y0, x0]:
            continue
        lab += 1
        stack, pts = [(y0, x0)], []
        labels[y0, x0] = lab
        while stack:
            y, x = stack.pop()
            pts.append((y, x))
            for yy, xx in ((y + 1, x), (y - 1, x), (y, x + 1), (y, x - 1)):
                if 0 <= yy < H and 0 <= xx < W and m[yy, xx] and not labels[yy, xx]:
                    labels[yy, xx] = lab
                    stack.append((yy, xx))
        if len(pts) > best_n:
            best, best_n = pts, len(pts)
    if best_n < min_pixels:
        return None
    p = np.array(best, np.float64)
    v, u = p[:, 0].mean(), p[:, 1].mean()
    cov = np.cov(p[:, 1], p[:, 0]) if best_n > 2 else np.eye(2)
    angle = 0.5 * np.arctan2(2 * cov[0, 1], cov[0, 0] - cov[1, 1])
    return Blob(float(u), float(v), int(best_n), float(angle))


@dataclass
class CameraModel:
    """A pinhole camera in MuJoCo's convention: looks along its −z, +y up, vertical field of view ``fovy``."""

    fovy_deg: float
    height: int
    width: int
    hand_from_camera: np.ndarray  # [4, 4] the mount: camera pose in the hand frame

    @property
    def focal(self) -> float:
        return 0.5 * self.height / np.tan(np.deg2rad(self.fovy_deg) / 2)

    def ray(self, u: float, v: float, world_from_camera: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Origin and unit direction (world frame) of the ray through pixel centre (u, v)."""
        f = self.focal
        d_cam = np.array([(u + 0.5 - self.width / 2) / f, -(v + 0.5 - self.height / 2) / f, -1.0])
        d = world_from_camera[:3, :3] @ d_cam
        return world_from_camera[:3, 3].copy(), d / np.linalg.norm(d)

    def to_plane(self, u: float, v: float, world_from_camera: np.ndarray, z: float) -> np.ndarray | None:
        """Where the ray through (u, v) meets the horizontal plane at height ``z`` (None if it points away)."""
        o, d = self.ray(u, v, world_from_camera)
        if abs(d[2]) < 1e-6:
            return None
        s = (z - o[2]) / d[2]
        return o + s * d if s > 0 else None

    def project(self, p: np.ndarray, world_from_camera: np.ndarray) -> tuple[float, float] | None:
        q = np.linalg.inv(world_from_camera) @ np.r_[p, 1.0]
        if q[2] >= -1e-6:
            return None
        f = self.focal
        return f * q[0] / -q[2] + self.width / 2 - 0.5, -f * q[1] / -q[2] + self.height / 2 - 0.5


def wrist_camera(image_size: tuple[int, int] = (96, 96)) -> CameraModel:
    """The twin's wrist camera, calibrated: intrinsics and its mount on ``panda_hand`` from the scene description."""
    import mujoco

    from echoarena.geometry import quat_to_matrix
    from echoarena.twin.scene import SceneConfig, build_scene

    m = build_scene(SceneConfig(objects=()))
    cam = m.camera("wrist")
    if m.body(int(m.cam_bodyid[cam.id])).name != "panda_hand":
        raise RuntimeError("the twin's wrist camera is not mounted on panda_hand")
    T = np.eye(4)
    w, x, y, z = m.cam_quat[cam.id]
    T[:3, :3] = quat_to_matrix(np.array([x, y, z, w]))
    T[:3, 3] = m.cam_pos[cam.id]
    del mujoco
    return CameraModel(float(m.cam_fovy[cam.id]), image_size[0], image_size[1], T)

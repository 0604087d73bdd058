"""The twin's fixed cameras as a calibrated camera rig: intrinsics and pose in the robot base frame.

A world model with end-effector maps (``echoarena train --ee-maps``) draws where the commanded tool-centre point
falls in each calibrated view (EnerVerse-AC's action maps); that needs each camera's projection, which a lab reads
from its own calibration and the twin reads from its MuJoCo scene. Cameras fixed to a moving body (the wrist camera)
are left out: the end effector sits at the same place in their image whatever the arm does.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["twin_calibration", "twin_mounts", "project", "dataset_calibration", "dataset_mounts", "CALIBRATION_FILE"]


def twin_calibration(image_size: tuple[int, int]) -> dict[str, dict]:
    """{camera: {"K": 3×3 intrinsics in pixels, "T_cam_base": 4×4 base→camera (OpenCV axes: x right, y down,
    z forward)}} for the twin's fixed cameras at ``image_size`` (height, width), read from the compiled scene."""
    import mujoco

    from echoarena.twin.scene import SceneConfig, build_scene

    m = build_scene(SceneConfig(objects=()))
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    H, W = image_size
    out = {}
    for i in range(m.ncam):
        if m.cam_bodyid[i] != 0:  # attached to a body that moves: no fixed calibration
            continue
        name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_CAMERA, i)
        f = 0.5 * H / math.tan(math.radians(float(m.cam_fovy[i])) / 2)
        K = np.array([[f, 0.0, W / 2], [0.0, f, H / 2], [0.0, 0.0, 1.0]])
        R_wc = d.cam_xmat[i].reshape(3, 3)  # MuJoCo camera axes: x right, y up, looking along −z
        R_wc = R_wc @ np.diag([1.0, -1.0, -1.0])  # → OpenCV's x right, y down, z forward
        T = np.eye(4)
        T[:3, :3] = R_wc.T
        T[:3, 3] = -R_wc.T @ d.cam_xpos[i]
        out[name] = {"K": K.tolist(), "T_cam_base": T.tolist()}
    return out


def twin_mounts(image_size: tuple[int, int]) -> dict[str, dict]:
    """{camera: {"K": intrinsics in pixels, "T_ee_cam": 4×4 camera pose in the end-effector frame (OpenCV axes),
    "arm": 0}} for the twin's cameras that ride on the arm (the wrist camera), at ``image_size`` (height, width):
    the camera's pose read from the compiled scene at the home pose, relative to the FK end-effector frame there
    (a rigid mount: the same at every pose, ``tests/test_wm.py``)."""
    import mujoco

    from echoarena import robots
    from echoarena.kinematics import Kinematics
    from echoarena.twin.env import START_JOINTS
    from echoarena.twin.scene import SceneConfig, build_scene

    m = build_scene(SceneConfig(objects=()))
    d = mujoco.MjData(m)
    emb = robots.get("panda")
    q = np.asarray(START_JOINTS, np.float64)
    for j, v in zip(emb.arms[0].joints, q, strict=False):
        d.qpos[m.jnt_qposadr[m.joint(j).id]] = v
    mujoco.mj_forward(m, d)
    ee = Kinematics.for_embodiment(emb).fk_all(q[None], check=False)[0, 0]
    H, W = image_size
    out = {}
    for i in range(m.ncam):
        if m.cam_bodyid[i] == 0:
            continue
        name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_CAMERA, i)
        f = 0.5 * H / math.tan(math.radians(float(m.cam_fovy[i])) / 2)
        T = np.eye(4)
        T[:3, :3] = d.cam_xmat[i].reshape(3, 3) @ np.diag([1.0, -1.0, -1.0])  # → OpenCV axes
        T[:3, 3] = d.cam_xpos[i]
        K = [[f, 0.0, W / 2], [0.0, f, H / 2], [0.0, 0.0, 1.0]]
        out[name] = {"K": K, "T_ee_cam": (np.linalg.inv(ee) @ T).tolist(), "arm": 0}
    return out


def project(calib: dict, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Points [N, 3] in the base frame → pixel coordinates [N, 2] (u right, v down; pixel centres at +0.5) and
    whether each lies in front of the camera [N]."""
    K, T = np.asarray(calib["K"]), np.asarray(calib["T_cam_base"])
    p = points @ T[:3, :3].T + T[:3, 3]
    z = p[:, 2]
    front = z > 1e-6
    uv = (p[:, :2] / np.where(front, z, 1.0)[:, None]) @ K[:2, :2].T + K[:2, 2]
    return uv, front


CALIBRATION_FILE = "meta/camera_calibration.json"


def dataset_calibration(root, image_size: tuple[int, int]) -> dict[str, dict]:
    """A dataset's fixed-camera calibration: ``meta/camera_calibration.json`` ({camera: {"K", "T_cam_base"}}, as
    ``twin_calibration`` writes it) when the dataset has one, the twin scene's for a dataset the twin generated, and
    none otherwise."""
    import json
    from pathlib import Path

    from echoarena.twin.generate import STATE_FILE

    root = Path(root)
    if (root / CALIBRATION_FILE).is_file():
        calib = json.loads((root / CALIBRATION_FILE).read_text())
        calib = {cam: c for cam, c in calib.items() if "T_ee_cam" not in c}  # the mounted ones: dataset_mounts
        for cam, c in calib.items():
            if np.asarray(c.get("K")).shape != (3, 3) or np.asarray(c.get("T_cam_base")).shape != (4, 4):
                raise ValueError(
                    f"{root / CALIBRATION_FILE}: camera {cam!r} needs 'K' (3×3 pixels) and 'T_cam_base' (4×4, base → "
                    "camera, OpenCV axes)"
                )
        return calib
    if (root / STATE_FILE).is_file():
        return twin_calibration(image_size)
    return {}


def dataset_mounts(root, image_size: tuple[int, int]) -> dict[str, dict]:
    """A dataset's cameras on the arm (``echoarena.wm.reprojection``'s mounts): the entries of
    ``meta/camera_calibration.json`` that give ``T_ee_cam`` (4×4 camera pose in the end-effector frame, OpenCV axes)
    instead of ``T_cam_base``, the twin scene's for a dataset the twin generated, and none otherwise."""
    import json
    from pathlib import Path

    from echoarena.twin.generate import STATE_FILE

    root = Path(root)
    if (root / CALIBRATION_FILE).is_file():
        calib = json.loads((root / CALIBRATION_FILE).read_text())
        mounts = {cam: c for cam, c in calib.items() if "T_ee_cam" in c}
        for cam, c in mounts.items():
            if np.asarray(c.get("K")).shape != (3, 3) or np.asarray(c["T_ee_cam"]).shape != (4, 4):
                raise ValueError(
                    f"{root / CALIBRATION_FILE}: camera {cam!r} needs 'K' (3×3 pixels) and 'T_ee_cam' (4×4, its pose "
                    "in the end-effector frame, OpenCV axes)"
                )
            c.setdefault("arm", 0)
        return mounts
    if (root / STATE_FILE).is_file():
        return twin_mounts(image_size)
    return {}

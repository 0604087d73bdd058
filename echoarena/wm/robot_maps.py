"""Robot maps: the robot itself, drawn at its commanded joints into each calibrated view, a per-frame image input.

Why: the arm is what the actions move, and its look at a pose is fixed by its geometry and the camera — yet a small
DiT trained for a few thousand steps draws it as a dark blur (``echoarena fidelity --frames``), and an object the
blurred hand reaches is smeared into it. End-effector maps (``echoarena.wm.ee_maps``) say where the tool-centre point
goes; these say which pixels the whole arm covers, how far away each is and which link it is. With the robot's
URDF (Pinocchio's and MuJoCo's shared kinematic tree) and the cameras' calibration this is a render, no learning:
MuJoCo draws the robot alone (its collision meshes, as the twin does) from each calibrated camera.

Each view gets ``channels(f)`` maps at latent resolution per frame, f = image pixels per latent cell:
0 … f²−1. the robot's silhouette at full image resolution, folded into the cell (space-to-depth: channel
   ``dy * f + dx`` holds pixel (f·y + dy, f·x + dx)), so the outline is exact even where a cell is partly arm;
f².  the mean depth of the robot pixels in the cell (metres / ``DEPTH_SCALE``; 0 where there are none);
f²+1. the mean position along the kinematic chain of the link those pixels show (0 base … 1 the deepest link).

Fixed cameras come from the calibration (``K``, ``T_cam_base``: ``echoarena.twin.calibration``), cameras on the arm
from their mounts (``K``, ``T_ee_cam`` on the arm's end-effector frame: ``echoarena.wm.reprojection``). A view with
neither gets zeros.
"""

from __future__ import annotations

import hashlib
import json
import threading
from pathlib import Path

import numpy as np
from tqdm import tqdm

from echoarena.kinematics import Kinematics
from echoarena.robots import Embodiment

__all__ = ["DEPTH_SCALE", "RobotMapper", "StackedMaps", "channels", "frame_maps"]

DEPTH_SCALE = 2.0  # metres per unit of the depth channel: a tabletop view's robot lies within ~2 m


def channels(fold: int) -> int:
    """Channels per view for ``fold`` image pixels per latent cell (a side)."""
    return fold * fold + 2


def _cv_to_mujoco(R: np.ndarray) -> np.ndarray:
    """An OpenCV camera rotation (x right, y down, z forward) as MuJoCo's (x right, y up, looking along −z)."""
    return R @ np.diag([1.0, -1.0, -1.0])


def _quat(R: np.ndarray) -> list[float]:
    import mujoco

    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R, np.float64).reshape(-1))
    return q.tolist()


class RobotMapper:
    """Joint targets → robot maps [T, V, channels, h, w] for the views ``cameras`` (in model order)."""

    def __init__(
        self,
        embodiment: Embodiment,
        calibration: dict[str, dict],
        mounts: dict[str, dict],
        cameras: list[str],
        image_size: tuple[int, int],
        latent_size: tuple[int, int],
        kinematics: Kinematics | None = None,
    ):
        if embodiment.urdf is None:
            raise ValueError(
                f"--robot-maps: draws the robot from its URDF, and {embodiment.name!r} has none; pass --embodiment "
                "PATH.urdf, or drop --robot-maps"
            )
        if not any(c in calibration or c in mounts for c in cameras):
            raise ValueError(
                f"--robot-maps: none of the views {cameras} has a camera calibration or mount (calibrated: "
                f"{sorted(calibration) or 'none'}, mounted: {sorted(mounts) or 'none'}); robot maps need at least one"
            )
        H, W = image_size
        h, w = latent_size
        if H % h or W % w or H // h != W // w:
            raise ValueError(
                f"--robot-maps: image {H}x{W} is not a whole number of {h}x{w} latent cells, alike each way"
            )
        self.embodiment, self.cameras = embodiment, list(cameras)
        self.calibration = {c: calibration[c] for c in cameras if c in calibration}
        self.mounts = {c: mounts[c] for c in cameras if c in mounts and c not in calibration}
        self.kin = kinematics or Kinematics.for_embodiment(embodiment)
        self.image_size, self.latent_size, self.fold = (H, W), (h, w), H // h
        self._local = threading.local()  # MuJoCo's model, data and GL renderer, one per thread
        self._check_frames()

    @property
    def channels(self) -> int:
        return channels(self.fold)

    def _check_frames(self) -> None:
        """Refuse, now and by name, what would otherwise fail at the first frame drawn: a file MuJoCo cannot build
        (a mesh it cannot find), a mounted camera on a frame MuJoCo does not keep."""
        spec = self._spec()
        try:
            spec.compile()
        except Exception as e:  # mujoco raises ValueError with the compiler's message
            raise ValueError(f"--robot-maps: MuJoCo could not build {self.embodiment.urdf}: {e}") from e
        names = {b.name for b in spec.bodies}
        for cam, m in self.mounts.items():
            frame = self.embodiment.arms[int(m.get("arm", 0))].ee_frame
            if frame not in names:
                raise ValueError(
                    f"--robot-maps: the mounted camera {cam!r} rides on {frame!r}, which MuJoCo does not keep as a "
                    f"body of {self.embodiment.urdf}; name a link as the end effector (--ee-frame)"
                )

    def _spec(self):
        """The robot file as a ``mujoco.MjSpec``: an MJCF as it is, a URDF with its collision meshes (as the twin)."""
        import mujoco

        from echoarena.urdf import mujoco_spec

        path = self.embodiment.urdf
        if not str(path).lower().endswith(".xml"):
            return mujoco_spec(path)  # refuses a file MuJoCo cannot read (a mesh it cannot find), naming it
        try:
            return mujoco.MjSpec.from_file(str(path))
        except Exception as e:  # mujoco raises ValueError with the parser's message
            raise ValueError(f"--robot-maps: MuJoCo could not load {path}: {e}") from e

    def _scene(self):
        """This thread's MuJoCo model of the robot alone with the rig's cameras, its data and renderer."""
        sc = getattr(self._local, "scene", None)
        if sc is not None:
            return sc
        import mujoco

        spec = self._spec()
        H, W = self.image_size
        spec.visual.global_.offwidth = max(W, 64)
        spec.visual.global_.offheight = max(H, 64)
        bodies = {b.name: b for b in spec.bodies}

        def camera(parent, name: str, K, R_cv: np.ndarray, pos: np.ndarray) -> None:
            K = np.asarray(K, np.float64)
            cam = parent.add_camera(name=name, pos=pos.tolist(), quat=_quat(_cv_to_mujoco(R_cv)))
            # Pinhole intrinsics in pixels: MuJoCo reads them once the sensor has a size (the unit cancels out).
            cam.resolution = [W, H]
            cam.sensor_size = [W * 1e-3, H * 1e-3]
            cam.focal_pixel = [float(K[0, 0]), float(K[1, 1])]
            # MuJoCo's principal offset moves the image the other way from OpenCV's c_x, c_y (tests/test_robot_maps.py)
            cam.principal_pixel = [float(W / 2 - K[0, 2]), float(H / 2 - K[1, 2])]

        for cam, c in self.calibration.items():
            T = np.linalg.inv(np.asarray(c["T_cam_base"], np.float64))  # camera → base
            camera(spec.worldbody, cam, c["K"], T[:3, :3], T[:3, 3])
        for cam, m in self.mounts.items():
            T = np.asarray(m["T_ee_cam"], np.float64)
            camera(bodies[self.embodiment.arms[int(m.get("arm", 0))].ee_frame], cam, m["K"], T[:3, :3], T[:3, 3])
        model = spec.compile()
        data = mujoco.MjData(model)
        # Each geom's link, as its position along the chain (0 base … 1 the deepest body).
        depth = np.zeros(model.nbody)
        for b in range(1, model.nbody):
            depth[b] = depth[model.body_parentid[b]] + 1
        chain = depth[model.geom_bodyid] / max(depth.max(), 1.0)
        qadr = {}
        for arm in self.embodiment.arms:
            for j in arm.joints + (arm.gripper.joints if arm.gripper else ()):
                qadr[j] = int(model.jnt_qposadr[model.joint(j).id])
        renderer = mujoco.Renderer(model, H, W)
        sc = self._local.scene = (model, data, renderer, chain.astype(np.float32), qadr)
        return sc

    def _pose(self, data, qadr: dict[str, int], joints: np.ndarray) -> None:
        for arm, sl, g in self.embodiment.arm_slices():
            for j, v in zip(arm.joints, joints[sl], strict=True):
                data.qpos[qadr[j]] = v
            if arm.gripper is not None:
                for j, v in zip(arm.gripper.joints, arm.gripper.to_joints(joints[g]), strict=True):
                    data.qpos[qadr[j]] = v

    def silhouettes(self, joints: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``joints`` [T, A] → full-resolution robot mask bool [T, V, H, W], depth (metres) and chain position
        float32 [T, V, H, W] (0 where the robot is not); views without a camera are empty."""
        import mujoco

        joints = np.asarray(joints, np.float64).reshape(-1, self.embodiment.action_dim)
        model, data, r, chain, qadr = self._scene()
        T, V, (H, W) = len(joints), len(self.cameras), self.image_size
        mask = np.zeros((T, V, H, W), bool)
        depth = np.zeros((T, V, H, W), np.float32)
        link = np.zeros((T, V, H, W), np.float32)
        drawn = [(v, c) for v, c in enumerate(self.cameras) if c in self.calibration or c in self.mounts]
        # One pass per kind of image over every frame: switching the renderer's mode is what costs, not a frame.
        for kind in ("segmentation", "depth"):
            getattr(r, f"enable_{kind}_rendering")()
            for t in range(T):
                self._pose(data, qadr, joints[t])
                mujoco.mj_kinematics(model, data)
                mujoco.mj_camlight(model, data)
                for v, cam in drawn:
                    r.update_scene(data, camera=cam)
                    img = r.render()
                    if kind == "segmentation":
                        hit = (img[..., 1] == mujoco.mjtObj.mjOBJ_GEOM) & (img[..., 0] >= 0)
                        mask[t, v] = hit
                        link[t, v][hit] = chain[img[..., 0][hit]]
                    else:
                        depth[t, v] = np.where(mask[t, v], img, 0.0)
            getattr(r, f"disable_{kind}_rendering")()
        return mask, depth, link

    def maps(self, joints: np.ndarray, poses: np.ndarray | None = None) -> np.ndarray:
        """``joints`` [T, A] (commanded targets, grippers included) → float32 [T, V, channels, h, w]. ``poses`` is
        accepted for the same call as ``EEMapper.maps`` (MuJoCo computes its own kinematics)."""
        mask, depth, link = self.silhouettes(joints)
        T, V = mask.shape[:2]
        (h, w), f = self.latent_size, self.fold
        m = mask.reshape(T, V, h, f, w, f).astype(np.float32)
        fold = m.transpose(0, 1, 3, 5, 2, 4).reshape(T, V, f * f, h, w)  # channel dy * f + dx
        n = m.sum((3, 5))
        mean = lambda x: np.where(n > 0, x.reshape(T, V, h, f, w, f).sum((3, 5)) / np.maximum(n, 1), 0.0)  # noqa: E731
        scalars = np.stack([np.clip(mean(depth) / DEPTH_SCALE, 0, 1), mean(link)], axis=2)
        # In steps of 1/255, so the maps a run caches as bytes (``frame_maps``) are the ones the closed loop draws.
        out = np.concatenate([fold, np.round(scalars * 255) / 255], axis=2)
        return out.astype(np.float32)

    def key(self) -> str:
        """What the maps depend on, hashed: the robot file, the rig, the views and the sizes (a cache key)."""
        blob = {
            "robot": [self.embodiment.name, Path(self.embodiment.urdf).name, Path(self.embodiment.urdf).stat().st_size],
            "rig": self.to_dict(),
            "cameras": self.cameras,
            "sizes": [self.image_size, self.latent_size],
            "version": 1,
        }
        return hashlib.sha256(json.dumps(blob, sort_keys=True, default=str).encode()).hexdigest()[:16]

    def to_dict(self) -> dict:
        return {"calibration": self.calibration, "mounts": self.mounts, "channels": self.channels, "fold": self.fold}


class StackedMaps:
    """Per-frame map inputs read as one: each part's channels in turn (end-effector maps first, then robot maps), as
    the DiT's map input is laid out."""

    def __init__(self, parts: list):
        if not parts:
            raise ValueError("StackedMaps: no maps to stack")
        self.parts = list(parts)

    @property
    def channels(self) -> int:
        return sum(int(p.channels) for p in self.parts)

    def maps(self, joints: np.ndarray, poses: np.ndarray | None = None) -> np.ndarray:
        return np.concatenate([p.maps(joints, poses=poses) for p in self.parts], axis=2)


def frame_commands(state: np.ndarray, actions: np.ndarray, n: int) -> np.ndarray:
    """The joints commanded at each of an episode's ``n`` frames: its first state at frame 0, then the action that
    led to each frame — a predicted frame's command in training, as a round's commands in the closed loop."""
    return np.concatenate([np.asarray(state[:1]), np.asarray(actions[: n - 1])]).astype(np.float64)


def frame_maps(dataset, mapper: RobotMapper, cache: Path | None = None, progress: bool = True) -> list[np.ndarray]:
    """Robot maps of every frame's command (``frame_commands``) of every episode of a ``LatentDataset``, uint8
    [T, V, channels, h, w] (the maps ×255), drawn once and then read from the cache beside the latents: a batch of
    clips needs hundreds of renders, a training step cannot wait for them."""
    import torch

    from echoarena.data.lerobot_v3 import LeRobotV3Dataset
    from echoarena.wm.latents import _dataset_fingerprint, cache_dir

    which = hashlib.sha256(json.dumps([int(e.index) for e in dataset.episodes]).encode()).hexdigest()[:8]
    fp = _dataset_fingerprint(LeRobotV3Dataset(dataset.root))
    path = (cache or cache_dir()) / f"{fp}-{which}-robot-{mapper.key()}.pt"  # episodes held out: another file
    if path.is_file():
        out = torch.load(path, weights_only=False)
        if len(out) == len(dataset.episodes) and all(
            len(m) == e.latents.shape[0] for m, e in zip(out, dataset.episodes, strict=True)
        ):
            return out
    out = []
    name = Path(dataset.root).name
    for e in tqdm(dataset.episodes, desc=f"robot maps {name}", disable=not progress, dynamic_ncols=True):
        joints = frame_commands(e.state, e.actions, e.latents.shape[0])
        out.append(np.round(mapper.maps(joints) * 255).astype(np.uint8))
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    torch.save(out, tmp)
    tmp.replace(path)
    return out

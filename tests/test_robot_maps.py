"""Robot maps (``echoarena.wm.robot_maps``): the robot drawn from its URDF and the rig's calibration lands where the
twin's own cameras see it, in the fixed view and in the camera on the hand."""

from __future__ import annotations

import os

import numpy as np
import pytest

os.environ.setdefault("MUJOCO_GL", "egl")

from echoarena import robots  # noqa: E402
from echoarena.twin.calibration import twin_calibration, twin_mounts  # noqa: E402
from echoarena.twin.env import START_JOINTS  # noqa: E402
from echoarena.wm.robot_maps import DEPTH_SCALE, RobotMapper, channels  # noqa: E402

SIZE = (128, 128)


def _scene_robot_masks(joints: np.ndarray) -> np.ndarray:
    """The twin scene itself (table, lights, its own cameras) at ``joints``: which pixels show a robot geom,
    [T, 2, H, W] for the side and wrist views."""
    import mujoco

    from echoarena.twin.scene import SceneConfig, build_scene

    m = build_scene(SceneConfig(objects=()))
    d = mujoco.MjData(m)
    emb = robots.get("panda")
    arm = emb.arms[0]
    robot_geoms = np.array(
        [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, b).startswith("panda") for b in m.geom_bodyid]
    )
    r = mujoco.Renderer(m, *SIZE)
    r.enable_segmentation_rendering()
    out = np.zeros((len(joints), 2, *SIZE), bool)
    for t, q in enumerate(joints):
        for j, v in zip(arm.joints, q[:7], strict=True):
            d.qpos[m.jnt_qposadr[m.joint(j).id]] = v
        for j, v in zip(arm.gripper.joints, arm.gripper.to_joints(q[7]), strict=True):
            d.qpos[m.jnt_qposadr[m.joint(j).id]] = v
        mujoco.mj_forward(m, d)
        for v, cam in enumerate(("side", "wrist")):
            r.update_scene(d, camera=cam)
            seg = r.render()
            geom = (seg[..., 1] == mujoco.mjtObj.mjOBJ_GEOM) & (seg[..., 0] >= 0)
            out[t, v] = geom & robot_geoms[np.where(geom, seg[..., 0], 0)]
    return out


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / max((a | b).sum(), 1))


def test_robot_maps_match_the_twins_cameras_and_fold_the_silhouette():
    emb = robots.get("panda")
    rng = np.random.default_rng(0)
    poses = np.stack([START_JOINTS] + [START_JOINTS + np.r_[rng.normal(0, 0.3, 7), -rng.random()] for _ in range(3)])
    poses[:, 7] = np.clip(poses[:, 7], 0.0, 1.0)
    rm = RobotMapper(emb, twin_calibration(SIZE), twin_mounts(SIZE), ["side", "wrist"], SIZE, (32, 32))
    mask, depth, link = rm.silhouettes(poses)
    truth = _scene_robot_masks(poses)
    for v, view in enumerate(("side", "wrist")):
        assert truth[:, v].any(axis=(1, 2)).sum() >= 2, view  # the test poses show the robot in both views
        for t in range(len(poses)):
            if truth[t, v].sum() > 30:
                assert _iou(mask[t, v], truth[t, v]) > 0.97, (view, t)
    assert (depth[mask] > 0.05).all() and (depth[~mask] == 0).all()
    assert 0 <= link.min() and link.max() <= 1 and link[mask].min() > 0

    maps = rm.maps(poses)
    assert maps.shape == (4, 2, channels(4), 32, 32) == (4, 2, 18, 32, 32)
    # Space-to-depth: channel dy * 4 + dx of cell (y, x) is pixel (4y + dy, 4x + dx); depth and link are cell means.
    t, v = 1, 0
    for dy, dx in ((0, 0), (1, 3), (3, 2)):
        np.testing.assert_array_equal(maps[t, v, dy * 4 + dx], mask[t, v, dy::4, dx::4])
    cell = mask[t, v].reshape(32, 4, 32, 4).sum((1, 3))
    y, x = np.argwhere(cell == 16)[0]
    want = depth[t, v, 4 * y : 4 * y + 4, 4 * x : 4 * x + 4].mean() / DEPTH_SCALE
    np.testing.assert_allclose(maps[t, v, 16, y, x], want, atol=0.5 / 255 + 1e-7)  # in steps of 1/255
    np.testing.assert_array_equal(np.round(maps[:, :, 16:] * 255), maps[:, :, 16:] * 255)
    empty = cell == 0
    assert empty.any() and (maps[t, v, 16][empty] == 0).all() and (maps[t, v, 17][empty] == 0).all()


def test_robot_maps_follow_the_intrinsics_and_refuse_what_they_cannot_draw():
    emb = robots.get("panda")
    calib = twin_calibration(SIZE)

    def shifted(du: float, dv: float) -> dict:
        return {
            c: dict(k, K=(np.asarray(k["K"]) + [[0, 0, du], [0, 0, dv], [0, 0, 0]]).tolist()) for c, k in calib.items()
        }

    q = np.array([[-0.25, 0.53, -0.19, -2.29, 0.21, 2.78, 0.99, 0.38]])  # reaching down into the side view's middle
    a = RobotMapper(emb, calib, {}, ["side", "wrist"], SIZE, (32, 32)).silhouettes(q)[0]
    right = RobotMapper(emb, shifted(8, 0), {}, ["side", "wrist"], SIZE, (32, 32)).silhouettes(q)[0]
    down = RobotMapper(emb, shifted(0, 8), {}, ["side", "wrist"], SIZE, (32, 32)).silhouettes(q)[0]
    assert a[0, 0].sum() > 500
    # c_x 8 px larger: the image moves 8 px right (OpenCV's convention); c_y 8 px larger: 8 px down
    assert _iou(right[0, 0, :, 8:], a[0, 0, :, :-8]) > 0.97 > _iou(right[0, 0], a[0, 0])
    assert _iou(down[0, 0, 8:], a[0, 0, :-8]) > 0.97 > _iou(down[0, 0], a[0, 0])
    assert not a[0, 1].any()  # no mount given for the wrist view: it gets nothing
    with pytest.raises(ValueError, match="none of the views"):
        RobotMapper(emb, {}, {}, ["side"], SIZE, (32, 32))
    with pytest.raises(ValueError, match="latent cells"):
        RobotMapper(emb, calib, {}, ["side"], SIZE, (30, 30))
    described = robots.Embodiment(name="joints-only", urdf=None, arms=emb.arms, cameras=("side",))
    with pytest.raises(ValueError, match="has none; pass --embodiment"):
        RobotMapper(described, calib, {}, ["side"], SIZE, (32, 32))


MESHLESS = """<robot name="lost"><link name="base"/><link name="arm"><collision><geometry>
<mesh filename="{mesh}"/></geometry></collision></link>
<joint name="j0" type="revolute"><parent link="base"/><child link="arm"/><axis xyz="0 0 1"/>
<limit lower="-1" upper="1" effort="1" velocity="1"/></joint></robot>"""


def test_a_robot_whose_meshes_cannot_be_found_is_refused_by_name(tmp_path):
    urdf = tmp_path / "lost.urdf"
    urdf.write_text(MESHLESS.format(mesh=str(tmp_path / "gone.stl")))
    emb = robots.from_file(urdf)
    calib = twin_calibration(SIZE)
    with pytest.raises(ValueError, match=r"--robot-maps: MuJoCo could not (load|build) .*lost\.urdf"):
        RobotMapper(emb, calib, {}, ["side"], SIZE, (32, 32))

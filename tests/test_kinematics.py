"""Pinocchio FK against MuJoCo's own body poses, SE(3) conversions, deltas, limits and IK."""

import mujoco
import numpy as np
import pytest

from echoarena import geometry as G
from echoarena import robots
from echoarena.kinematics import Kinematics
from echoarena.urdf import mujoco_spec

# The frames compared on each robot: end effector and the bodies along the chain.
FRAMES = {
    "panda": ["panda_link3", "panda_link7", "panda_hand", "panda_hand_tcp", "panda_leftfinger", "panda_rightfinger"],
    "ur5": ["upper_arm_link", "wrist_3_link", "ee_link", "tool0"],
    "so101": ["upper_arm_link", "wrist_link", "gripper_link", "gripper_frame_link", "moving_jaw_so101_v1_link"],
}


@pytest.mark.parametrize("name", sorted(FRAMES))
def test_fk_matches_mujoco_body_poses(name):
    emb = robots.get(name)
    kin = Kinematics(emb)
    model = mujoco_spec(emb.urdf).compile()
    data = mujoco.MjData(model)
    rng = np.random.default_rng(7)
    lo, hi = emb.action_bounds()
    lo, hi = np.maximum(lo, -np.pi), np.minimum(hi, np.pi)
    worst_p = worst_r = 0.0
    for _ in range(200):
        a = rng.uniform(lo, hi)
        q = kin.configuration(a)
        # MuJoCo's qpos for these URDFs is the same joint list in the same order (no free base, no continuous joints).
        data.qpos[:] = [q[kin._joint_q[model.joint(j).name]] for j in range(model.njnt)]
        mujoco.mj_kinematics(model, data)
        poses = kin.link_poses(a, FRAMES[name])
        for frame, T in poses.items():
            b = model.body(frame).id
            worst_p = max(worst_p, float(np.abs(T[0, :3, 3] - data.xpos[b]).max()))
            R_mj = data.xmat[b].reshape(3, 3)
            worst_r = max(worst_r, float(G.rotation_angle(T[0, :3, :3].T @ R_mj)))
    assert worst_p <= 1e-6, f"{name}: FK position differs from MuJoCo by {worst_p:.2e} m"
    assert worst_r <= 1e-6, f"{name}: FK rotation differs from MuJoCo by {worst_r:.2e} rad"


def test_fk_end_effector_matches_mujoco_site_in_twin():
    """The twin's tool-centre site sits exactly where Pinocchio puts panda_hand_tcp."""
    from echoarena.twin.env import TwinConfig, TwinEnv

    env = TwinEnv("pick_place_red", TwinConfig(render=False))
    env.reset(3)
    kin = Kinematics(env.embodiment)
    T = kin.fk(env.state().astype(np.float64))[0]
    assert np.abs(T[:3, 3] - env.tcp_position()).max() < 1e-6


def test_batched_fk_shape_and_dual_arm():
    emb = robots.get("baxter")
    kin = Kinematics(emb)
    assert emb.dual_arm and emb.action_dim == 16
    lo, hi = emb.action_bounds()
    chunk = np.random.default_rng(0).uniform(lo, hi, (15, emb.action_dim))
    both = kin.fk_all(chunk)
    assert both.shape == (15, 2, 4, 4)
    np.testing.assert_allclose(kin.fk(chunk, arm=1), both[:, 1])
    assert not np.allclose(both[:, 0, :3, 3], both[:, 1, :3, 3])


def test_pose_representations_round_trip():
    rng = np.random.default_rng(1)
    q = rng.normal(size=(50, 4))
    R = G.quat_to_matrix(q)
    np.testing.assert_allclose(R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)
    T = np.zeros((50, 4, 4))
    T[:, :3, :3], T[:, :3, 3], T[:, 3, 3] = R, rng.normal(size=(50, 3)), 1
    np.testing.assert_allclose(G.pos_quat_to_pose(G.pose_to_pos_quat(T)), T, atol=1e-12)
    np.testing.assert_allclose(G.pos_rot6d_to_pose(G.pose_to_pos_rot6d(T)), T, atol=1e-12)
    # xyzw convention and the identity
    np.testing.assert_allclose(G.matrix_to_quat(np.eye(3)), [0, 0, 0, 1])
    # a known rotation: 90° about z
    Rz = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1.0]])
    np.testing.assert_allclose(G.matrix_to_quat(Rz), [0, 0, np.sqrt(0.5), np.sqrt(0.5)], atol=1e-12)
    np.testing.assert_allclose(G.matrix_to_rot6d(Rz), [0, 1, 0, -1, 0, 0])


def test_deltas_compose_back_to_poses():
    emb = robots.get("panda")
    kin = Kinematics(emb)
    lo, hi = emb.action_bounds()
    chunk = np.random.default_rng(2).uniform(lo, hi, (16, emb.action_dim))
    g = kin.fk(chunk)
    d = G.relative_deltas(g)
    assert d.shape == (15, 4, 4)
    np.testing.assert_allclose(g[0] @ d[0], g[1], atol=1e-12)
    np.testing.assert_allclose(G.compose_deltas(g[0], d), g, atol=1e-10)
    # Deltas are frame-invariant: moving the whole trajectory by a rigid transform leaves them unchanged.
    M = G.pos_quat_to_pose(np.array([0.3, -0.2, 0.1, 0.1, 0.2, 0.3, 0.9]))
    np.testing.assert_allclose(G.relative_deltas(M @ g), d, atol=1e-10)


def test_joint_limits_are_enforced_with_a_clear_error():
    emb = robots.get("panda")
    kin = Kinematics(emb)
    a = np.zeros((3, emb.action_dim))
    a[:, 3] = -1.0  # panda_joint4 must be in [-3.0718, -0.0698]
    kin.fk(a)
    a[1, 3] = 0.5
    with pytest.raises(robots.JointLimitError, match=r"actions\[1\]\[3\]: panda_joint4 = 0.5000 is outside"):
        kin.fk(a)
    with pytest.raises(ValueError, match=r"expected shape \[T, 8\]"):
        kin.fk(np.zeros((3, 7)))
    a[1, 3] = np.nan
    with pytest.raises(ValueError, match="must be finite"):
        kin.fk(a)
    a[1, 3], a[2, 7] = -1.0, 1.5
    with pytest.raises(robots.JointLimitError, match="right_gripper"):
        kin.fk(a)


def test_ik_reaches_reachable_targets():
    emb = robots.get("panda")
    kin = Kinematics(emb)
    rng = np.random.default_rng(3)
    home = np.array([0.0, -0.35, 0.0, -2.3, 0.0, 1.95, 0.785])
    ok = 0
    for _ in range(20):
        q_true = np.clip(home + rng.normal(0, 0.3, 7), *(b[:7] for b in emb.action_bounds()))
        target = kin.fk(np.r_[q_true, 1.0])[0]
        res = kin.ik(target, home)
        ok += res.converged
        if res.converged:
            reached = kin.fk(np.r_[res.q, 1.0])[0]
            assert np.abs(reached[:3, 3] - target[:3, 3]).max() < 2e-4
    assert ok >= 18, f"IK converged on only {ok}/20 reachable targets"


def test_unknown_embodiment_and_user_urdf(tmp_path):
    with pytest.raises(KeyError, match="unknown embodiment 'nope'"):
        robots.get("nope")
    urdf = robots.get("ur5").urdf
    emb = robots.from_urdf(urdf, ee_frame="tool0", name="my_ur5")
    assert emb.action_dim == 6 and emb.arms[0].ee_frame == "tool0"
    assert Kinematics(emb).fk(np.zeros(6)).shape == (1, 4, 4)


# A 3-joint arm with one slide finger, in MuJoCo's default degrees: the hinge ranges are degrees, the slide's metres.
TINY_MJCF = """<mujoco model="tinyarm">
  <worldbody>
    <body name="base">
      <geom type="cylinder" size="0.05 0.05"/>
      <body name="link1" pos="0 0 0.1">
        <joint name="j1" type="hinge" axis="0 0 1" range="-150 150"/>
        <geom type="capsule" fromto="0 0 0 0 0 0.3" size="0.03"/>
        <body name="link2" pos="0 0 0.3" euler="0 0 30">
          <joint name="j2" type="hinge" axis="0 1 0" range="-90 90"/>
          <geom type="capsule" fromto="0 0 0 0.3 0 0" size="0.03"/>
          <body name="link3" pos="0.3 0 0">
            <joint name="j3" type="hinge" axis="0 1 0" range="-90 90"/>
            <geom type="capsule" fromto="0 0 0 0.1 0 0" size="0.02"/>
            <body name="hand" pos="0.1 0 0">
              <geom type="box" size="0.02 0.04 0.02"/>
              <body name="finger" pos="0.02 0 0">
                <joint name="finger" type="slide" axis="0 1 0" range="0 0.04"/>
                <geom type="box" size="0.01 0.005 0.02"/>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
"""


def test_an_mjcf_robot_loads_through_pinocchio_with_mujocos_limits(tmp_path):
    """An MJCF file is a robot as a URDF is: Pinocchio's FK matches MuJoCo's body poses, the limits are MuJoCo's
    (degrees made radians, a slide's metres kept — Pinocchio's own MJCF limits scale slides too), the gripper is the
    named finger, and the default end effector is the link that finger hangs from."""
    from echoarena.wm.interfaces import ActionInterface

    xml = tmp_path / "tinyarm.xml"
    xml.write_text(TINY_MJCF)
    emb = robots.from_file(xml, gripper_joints="finger")
    assert emb.action_names == ["j1", "j2", "j3", "finger"] and emb.arms[0].ee_frame == "hand"
    assert "end effector hand (the link the gripper joint finger hangs from" in emb.description
    lo, hi = emb.action_bounds()
    np.testing.assert_allclose(hi, [np.radians(150), np.pi / 2, np.pi / 2, 0.04])
    np.testing.assert_allclose(lo, [-np.radians(150), -np.pi / 2, -np.pi / 2, 0.0])
    assert robots.get(str(xml)).action_dim == 4  # a path works wherever a registry name does
    model = mujoco.MjModel.from_xml_path(str(xml))
    data = mujoco.MjData(model)
    kin = Kinematics(emb)
    rng = np.random.default_rng(3)
    for q in lo + (hi - lo) * rng.uniform(0.05, 0.95, size=(20, 4)):
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        for body in ("hand", "finger"):
            b = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, body)
            np.testing.assert_allclose(kin.link_poses(q[None], [body])[body][0, :3, 3], data.xpos[b], atol=1e-9)
    # the finger moves no end-effector pose, so the task-space features carry it as a channel of its own
    it = ActionInterface("ee_pose", emb)
    assert it.carried == [[3]] and it.dim == 10
    chunk = lo + (hi - lo) * rng.uniform(0.1, 0.9, size=(5, 4))
    np.testing.assert_allclose(it.raw_features(chunk, chunk[0])[:, 9], chunk[:, 3], atol=1e-6)
    # its description rebuilds it: limits from the description (MuJoCo not needed), FK from the file
    back = robots.Embodiment.from_dict(emb.to_dict())
    assert back == emb and back.limits() == emb.limits()


def test_a_urdf_gripper_and_end_effector_from_arguments():
    """--gripper-joints on a URDF: the finger joint becomes the gripper, its own channel (or one [0, 1] value), and
    the hand it hangs from the default end effector; ee_pose carries it. Without a declared gripper, a joint off the
    chain to the end-effector frame is carried too, not dropped (old models keep their gripper-only features)."""
    from echoarena.wm.interfaces import ActionInterface

    urdf = robots.get("panda").urdf
    emb = robots.from_file(urdf, gripper_joints="panda_finger_joint1")
    assert emb.arms[0].ee_frame == "panda_hand" and emb.action_names[-1] == "panda_finger_joint1"
    assert emb.action_bounds()[1][-1] == pytest.approx(0.04) and emb.arms[0].gripper.channels == "joints"
    value = robots.from_file(urdf, gripper_joints="panda_finger_joint1", gripper_channels="value")
    assert value.action_names[-1] == "right_gripper" and value.action_bounds()[1][-1] == 1.0
    assert ActionInterface("ee_pose", emb).carried == [[7]] == ActionInterface("ee_delta", value).carried
    bare = robots.from_file(urdf, ee_frame="panda_hand_tcp")  # the finger joint is an arm joint here
    assert bare.action_dim == 8 and ActionInterface("ee_pose", bare).carried == [[7]]
    assert robots.from_file(robots.get("ur5").urdf).arms[0].ee_frame == "wrist_3_link"  # the last joint's child
    # a model saved before `carried` existed: the gripper's channels, as it was trained
    legacy = {"name": "ee_pose", "dim": 10, "mean": None, "std": None}
    assert ActionInterface.from_dict(legacy, robots.get("panda")).carried == [[7]]
    assert robots.Embodiment.from_dict(robots.get("panda").to_dict()) == robots.get("panda")


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"gripper_joints": "nope"}, r"^--gripper-joints: nope not among tinyarm.xml's joints \(j1, j2, j3, finger\)"),
        ({"gripper_joints": "j1,j2,j3,finger"}, r"^--gripper-joints: leaves no arm joint"),
        ({"ee_frame": "palm"}, r"^--ee-frame 'palm' is not a frame of tinyarm.xml; its links: base, link1"),
    ],
)
def test_bad_robot_arguments_name_the_flag(tmp_path, kwargs, match):
    xml = tmp_path / "tinyarm.xml"
    xml.write_text(TINY_MJCF)
    with pytest.raises(ValueError, match=match) as e:
        robots.from_file(xml, **kwargs)
    assert "\n" not in str(e.value)


@pytest.mark.parametrize("suffix, text", [(".xml", "<mujoco><worldbody><body"), (".urdf", "<robot><link")])
def test_a_robot_file_pinocchio_cannot_parse_is_one_line(tmp_path, suffix, text):
    path = tmp_path / f"broken{suffix}"
    path.write_text(text)
    with pytest.raises(ValueError, match=r"^--embodiment .*broken.*: Pinocchio cannot read it as (MJCF|URDF)") as e:
        robots.from_file(path)
    assert "\n" not in str(e.value)

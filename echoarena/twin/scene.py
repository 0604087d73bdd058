"""The twin's MuJoCo scene: example-robot-data's Panda on a table, the task's objects, two cameras.

Built with ``mujoco.MjSpec`` from the same URDF Pinocchio reads, so the simulator and the kinematics share one
kinematic tree. Physics choices (from what was seen on this machine, see REFERENCE.md):

* gravity compensation on the arm's bodies, so joint position actuators track without sag;
* the two finger joints coupled by an equality and driven by one actuator; open width 8 cm > the 4 cm cubes;
* elliptic friction cones with a high ``impratio`` so grasps hold.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from echoarena import robots
from echoarena.urdf import mujoco_spec

__all__ = ["ObjectSpec", "OBJECTS", "build_scene", "SceneConfig", "CUBE_HALF", "SIDE_CAMERA"]

CUBE_HALF = 0.025  # metres: 5 cm cubes, at least 12 px across in the 128-px side view (`echoarena twin tasks --sizes`)
PLATE_RADIUS = 0.075
TARGET_HALF = 0.05


@dataclass(frozen=True)
class ObjectSpec:
    kind: str  # "cube", "plate", "target", "cylinder"
    rgba: tuple[float, float, float, float]


OBJECTS: dict[str, ObjectSpec] = {
    "red_cube": ObjectSpec("cube", (0.85, 0.12, 0.1, 1)),
    "green_cube": ObjectSpec("cube", (0.1, 0.7, 0.2, 1)),
    "yellow_cube": ObjectSpec("cube", (0.95, 0.85, 0.1, 1)),
    "blue_cube": ObjectSpec("cube", (0.12, 0.3, 0.9, 1)),
    "plate": ObjectSpec("plate", (0.92, 0.92, 0.88, 1)),
    "target": ObjectSpec("target", (0.95, 0.5, 0.1, 1)),
    # The distractor's colour is re-drawn per episode (see tasks.py); this is only its compile-time default.
    "distractor": ObjectSpec("cylinder", (0.6, 0.3, 0.7, 1)),
}

# Where the third-person camera sits and what it looks at (robot base frame, metres; field of view in degrees).
SIDE_CAMERA = {"pos": (0.88, 0.0, 0.54), "target": (0.5, 0.0, 0.03), "fovy": 44.0}

ARM_KP = (4500.0, 4500.0, 3500.0, 3500.0, 2000.0, 2000.0, 2000.0)  # as in MuJoCo Menagerie's Panda
ARM_FORCE = (87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0)


@dataclass(frozen=True)
class SceneConfig:
    """What changes the compiled model. Image size is a renderer setting, so it lives in the env config."""

    objects: tuple[str, ...]
    timestep: float = 0.002
    max_image_size: tuple[int, int] = (480, 640)  # offscreen buffer (height, width) upper bound


def _add_object(spec: mujoco.MjSpec, name: str, obj: ObjectSpec) -> None:
    wb = spec.worldbody
    if obj.kind == "target":
        # A flat marker on the table: no collisions, placed per episode through its mocap pose.
        body = wb.add_body(name=name, mocap=True, pos=[0.5, 0, 0.0005])
        body.add_geom(
            name=f"{name}_geom",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[TARGET_HALF, TARGET_HALF, 0.0005],
            rgba=list(obj.rgba),
            contype=0,
            conaffinity=0,
        )
        return
    body = wb.add_body(name=name, pos=[0.5, 0, 0.1])
    body.add_freejoint(name=f"{name}_joint")
    common = dict(rgba=list(obj.rgba), friction=[1.0, 0.02, 0.001], condim=4, solref=[0.005, 1])
    if obj.kind == "cube":
        body.add_geom(name=f"{name}_geom", type=mujoco.mjtGeom.mjGEOM_BOX, size=[CUBE_HALF] * 3, mass=0.05, **common)
    elif obj.kind == "plate":
        body.add_geom(
            name=f"{name}_geom", type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[PLATE_RADIUS, 0.006], mass=0.4, **common
        )
    elif obj.kind == "cylinder":
        body.add_geom(
            name=f"{name}_geom", type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[CUBE_HALF, 0.03], mass=0.08, **common
        )
    else:
        raise ValueError(f"unknown object kind {obj.kind!r} for {name!r}")


def build_scene(cfg: SceneConfig) -> mujoco.MjModel:
    """Compile the tabletop scene with the Panda and ``cfg.objects``."""
    emb = robots.get("panda")
    spec = mujoco_spec(emb.urdf)
    spec.modelname = "echoarena_twin"
    opt = spec.option
    opt.timestep = cfg.timestep
    opt.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    opt.impratio = 10.0
    opt.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.visual.global_.offwidth = cfg.max_image_size[1]
    spec.visual.global_.offheight = cfg.max_image_size[0]
    spec.visual.quality.shadowsize = 1024
    spec.visual.headlight.ambient = [0.35, 0.35, 0.35]
    spec.visual.headlight.diffuse = [0.5, 0.5, 0.5]

    # The arm: gravity compensation, light joint damping and armature for a stiff, stable position servo.
    arm = emb.arms[0]
    for body in spec.bodies:
        if body.name.startswith("panda_") and body.name != "panda_link0":
            body.gravcomp = 1.0
    for geom in spec.geoms:  # Franka white links, dark hand and fingers
        dark = any(k in geom.name or k in (geom.meshname or "") for k in ("hand", "finger", "link7"))
        geom.rgba = [0.25, 0.25, 0.27, 1] if dark else [0.92, 0.92, 0.94, 1]
    for j in spec.joints:
        if j.name in arm.joints:
            j.armature = 0.1
            j.damping = [1.0, 0.0, 0.0]
        elif j.name in arm.gripper.joints:
            j.damping = [5.0, 0.0, 0.0]
            j.armature = 0.01
    for name, kp, force in zip(arm.joints, ARM_KP, ARM_FORCE, strict=True):
        act = spec.add_actuator(name=f"act_{name}", target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.set_to_position(kp=kp, dampratio=1.0)
        lo, hi = emb.limits()[name]
        act.ctrlrange = [lo, hi]
        act.ctrllimited = True
        act.forcerange = [-force, force]
        act.forcelimited = True
    f1, f2 = arm.gripper.joints
    # The URDF declares finger_joint2 a mimic of finger_joint1; MuJoCo turns that into the joint equality that
    # couples the fingers, so one actuator on finger_joint1 drives both.
    if not any(e.type == mujoco.mjtEq.mjEQ_JOINT for e in spec.equalities):
        eq = spec.add_equality(name="finger_coupling", type=mujoco.mjtEq.mjEQ_JOINT, name1=f2, name2=f1)
        eq.data[:5] = [0, 1, 0, 0, 0]
    grip = spec.add_actuator(name="act_gripper", target=f1, trntype=mujoco.mjtTrn.mjTRN_JOINT)
    grip.set_to_position(kp=800.0, dampratio=1.0)
    grip.ctrlrange = [0.0, 0.04]
    grip.ctrllimited = True
    grip.forcerange = [-30.0, 30.0]
    grip.forcelimited = True

    # Frames the tasks and cameras need: the tool-centre point and a wrist camera on the hand.
    for body in spec.bodies:
        if body.name == "panda_hand_tcp":
            body.add_site(name="tcp", size=[0.005, 0.005, 0.005], rgba=[0, 0, 0, 0])
        if body.name == "panda_hand":
            # Looks along the hand's +z (towards the fingers) from just behind and beside the fingers.
            cam = body.add_camera(name="wrist", pos=[0.1, 0.0, 0.02], fovy=80.0)
            cam.quat = _quat_looking_along_hand(tilt_deg=-32.0)

    wb = spec.worldbody
    spec.add_texture(
        name="sky",
        type=mujoco.mjtTexture.mjTEXTURE_SKYBOX,
        builtin=mujoco.mjtBuiltin.mjBUILTIN_GRADIENT,
        rgb1=[0.75, 0.8, 0.85],
        rgb2=[0.35, 0.38, 0.42],
        width=64,
        height=64,
    )
    wb.add_light(name="key", pos=[0.45, 0.1, 1.8], dir=[0.0, 0.0, -1.0], diffuse=[0.6, 0.6, 0.6], castshadow=True)
    wb.add_light(name="fill", pos=[1.2, 0.8, 1.2], dir=[-0.6, -0.5, -0.8], diffuse=[0.25, 0.25, 0.25], castshadow=False)
    tex = spec.add_texture(
        name="wood",
        type=mujoco.mjtTexture.mjTEXTURE_2D,
        builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER,
        rgb1=[0.62, 0.5, 0.38],
        rgb2=[0.58, 0.47, 0.35],
        width=256,
        height=256,
    )
    mat = spec.add_material(name="table", rgba=[1, 1, 1, 1])
    mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = tex.name
    mat.texrepeat = [8, 8]
    wb.add_geom(
        name="table",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[0.55, 0.6, 0.02],
        pos=[0.35, 0.0, -0.02],
        material="table",
        friction=[1.0, 0.02, 0.001],
        condim=4,
    )
    wb.add_geom(
        name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[3, 3, 0.1], pos=[0, 0, -0.75], rgba=[0.3, 0.32, 0.35, 1]
    )
    wb.add_geom(
        name="backdrop",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[1.5, 0.01, 1.0],
        pos=[0.4, -0.9, 0.2],
        rgba=[0.55, 0.6, 0.65, 1],
        contype=0,
        conaffinity=0,
    )
    # The third-person camera (named "side", as Franka-Real's), framed like a real evaluation view: across the table
    # from the robot, 0.6–0.7 m from the workspace and looking down at it, so the task objects span 13–30 px at 128²
    # rather than 4–6 px at 96² from the old 1.2 m corner view; the arm enters the frame as it reaches.
    wb.add_camera(
        name="side",
        pos=list(SIDE_CAMERA["pos"]),
        fovy=SIDE_CAMERA["fovy"],
        mode=mujoco.mjtCamLight.mjCAMLIGHT_TARGETBODY,
        targetbody="side_target",
    )
    wb.add_body(name="side_target", pos=list(SIDE_CAMERA["target"]))

    for name in cfg.objects:
        if name not in OBJECTS:
            raise ValueError(f"unknown twin object {name!r}; known: {', '.join(OBJECTS)}")
        _add_object(spec, name, OBJECTS[name])
    return spec.compile()


def _quat_looking_along_hand(tilt_deg: float) -> list[float]:
    """Camera orientation (w, x, y, z) in the hand frame: MuJoCo cameras look along their −z, so flip z to the
    hand's +z, then tilt towards the fingers' centre line."""
    flip = np.array([0.0, 1.0, 0.0, 0.0])  # 180° about x: camera −z = hand +z
    a = np.deg2rad(tilt_deg) / 2
    tilt = np.array([np.cos(a), 0.0, -np.sin(a), 0.0])  # about the camera's y axis
    out = np.empty(4)
    mujoco.mju_mulQuat(out, flip, tilt)
    return out.tolist()

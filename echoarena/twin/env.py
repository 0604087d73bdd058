"""The twin environment: the MuJoCo scene stepped at the control rate, rendered from two cameras, judged from state.

One :class:`TwinEnv` is one scene for one task. ``reset(seed)`` draws the layout from ``seed`` alone, so the same
seed gives the same initial scene — and, MuJoCo and the renderer being deterministic, the same frames — in every
process; that is what lets the arena run an episode in the twin and in the world model from the same start.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from echoarena import robots  # noqa: E402
from echoarena.chunks import ActionChunk  # noqa: E402
from echoarena.twin.scene import CUBE_HALF, OBJECTS, SceneConfig, build_scene  # noqa: E402
from echoarena.twin.tasks import (  # noqa: E402
    DISTRACTOR_COLOURS,
    Outcome,
    Task,
    get_task,
    source_near_destination,
    source_on_destination,
)

__all__ = ["TwinConfig", "TwinEnv", "Observation", "HOME_Q", "START_JOINTS", "first_frames"]

HOME_Q = np.array([0.0, -0.35, 0.0, -2.3, 0.0, 1.95, 0.785])  # tool above the workspace centre, pointing down
# Every twin episode starts at the home pose with the gripper open; so does its world-model copy.
START_JOINTS = np.r_[HOME_Q, 1.0]
CUBES = tuple(n for n, o in OBJECTS.items() if o.kind == "cube")  # the colours a recoloured episode's cubes take
RECOLOUR_STREAM = 7  # the recolouring's own random stream beside the layout's (TwinConfig.recolour)
FINGER_OPEN = 0.04  # metres per finger at gripper value 1


@dataclass(frozen=True)
class TwinConfig:
    image_size: tuple[int, int] = (128, 128)  # (height, width) per view: small, so that CPU training is possible
    control_hz: float = 10.0
    physics_dt: float = 0.002
    cameras: tuple[str, ...] = ("side", "wrist")
    render: bool = True
    # Paint each episode's cubes in colours drawn from the four cube colours (distinct, per seed) instead of their
    # names' own. Pre-training data for a world model: in the tasks a colour always plays one role (the blue cube is
    # only ever pushed, the green one grasped), and a model that learns the role for the colour repaints a pushed cube
    # green in closed loop (benchmarks.closed_loop_objects' "repainted"). Rubrics read bodies, not colours.
    recolour: bool = False

    def __post_init__(self) -> None:
        h, w = self.image_size
        if not (16 <= h <= 480 and 16 <= w <= 640):
            raise ValueError(f"image_size {self.image_size}: height must be in [16, 480] and width in [16, 640]")
        substeps = 1.0 / (self.control_hz * self.physics_dt)
        if self.control_hz <= 0 or abs(substeps - round(substeps)) > 1e-6 or round(substeps) < 1:
            raise ValueError(
                f"control_hz={self.control_hz} must divide the physics rate 1/physics_dt={1 / self.physics_dt:g} Hz"
            )
        unknown = set(self.cameras) - {"side", "wrist"}
        if unknown or not self.cameras:
            raise ValueError(f"cameras {self.cameras}: choose from 'side' and 'wrist'")

    @property
    def substeps(self) -> int:
        return int(round(1.0 / (self.control_hz * self.physics_dt)))


@dataclass
class Observation:
    images: dict[str, np.ndarray]  # camera → uint8 [H, W, 3]
    state: np.ndarray  # measured joints (7) + gripper value in [0, 1]
    instruction: str
    step: int
    info: dict = field(default_factory=dict)


class TwinEnv:
    """Ground-truth environment for one task. Not thread-safe; one per process or thread."""

    def __init__(self, task: str | Task, config: TwinConfig | None = None):
        self.task = get_task(task) if isinstance(task, str) else task
        self.config = config or TwinConfig()
        self.embodiment = robots.get("panda")
        self.model = build_scene(SceneConfig(objects=self.task.objects, timestep=self.config.physics_dt))
        self.data = mujoco.MjData(self.model)
        self._renderer = None
        if self.config.render:
            h, w = self.config.image_size
            self._renderer = mujoco.Renderer(self.model, h, w)
        m = self.model
        self._arm_qadr = np.array([m.jnt_qposadr[m.joint(j).id] for j in self.embodiment.arms[0].joints])
        self._finger_qadr = m.jnt_qposadr[m.joint("panda_finger_joint1").id]
        self._obj_qadr = {
            n: m.jnt_qposadr[m.joint(f"{n}_joint").id] for n in self.task.objects if OBJECTS[n].kind != "target"
        }
        self._body = {n: m.body(n).id for n in self.task.objects}
        self._tcp = m.site("tcp").id
        fingers = {m.body("panda_leftfinger").id, m.body("panda_rightfinger").id}
        self._finger_geoms = {g for g in range(m.ngeom) if m.geom_bodyid[g] in fingers}
        robot_bodies = {b for b in range(m.nbody) if m.body(b).name.startswith("panda_")}
        self._robot_geoms = {g for g in range(m.ngeom) if m.geom_bodyid[g] in robot_bodies}
        self._geom_body = m.geom_bodyid.copy()
        self.lower, self.upper = self.embodiment.action_bounds()
        self.seed: int | None = None
        self.layout: dict | None = None
        self.t = 0
        self._ctrl = np.zeros(m.nu)
        self._stages = Outcome(rubric=self.task.rubric)
        self._rest_z: dict[str, float] = {}

    # -- episode -------------------------------------------------------------------------------------------
    def reset(self, seed: int) -> Observation:
        self.seed = int(seed)
        rng = np.random.default_rng([self.seed, _stable_hash(self.task.name)])
        self.layout = self.task.sample_layout(rng)
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        d.qpos[self._arm_qadr] = HOME_Q
        d.qpos[self._finger_qadr : self._finger_qadr + 2] = FINGER_OPEN
        for name, (x, y, yaw) in self.layout["poses"].items():
            kind = OBJECTS[name].kind
            quat = [np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)]
            if kind == "target":
                mid = m.body_mocapid[self._body[name]]
                d.mocap_pos[mid] = [x, y, 0.0005]
                d.mocap_quat[mid] = quat
                continue
            z = {"cube": CUBE_HALF, "plate": 0.006, "cylinder": 0.03}[kind]
            a = self._obj_qadr[name]
            d.qpos[a : a + 3] = [x, y, z + 0.0005]
            d.qpos[a + 3 : a + 7] = quat
        gid = m.geom("distractor_geom").id
        m.geom_rgba[gid] = DISTRACTOR_COLOURS[self.layout["distractor_colour"]]
        cubes = [n for n in self.task.objects if OBJECTS[n].kind == "cube"]
        painted = dict(zip(cubes, cubes, strict=True))
        if self.config.recolour:  # its own draw, so that the layout of every seed stays what it is without it
            pick = np.random.default_rng([self.seed, _stable_hash(self.task.name), RECOLOUR_STREAM])
            painted = dict(zip(cubes, (CUBES[i] for i in pick.permutation(len(CUBES))[: len(cubes)]), strict=True))
            self.layout["cube_colours"] = painted
        for name, colour in painted.items():
            m.geom_rgba[m.geom(f"{name}_geom").id] = OBJECTS[colour].rgba
        self._ctrl = np.concatenate([HOME_Q, [FINGER_OPEN]])
        d.ctrl[:] = self._ctrl
        mujoco.mj_forward(m, d)
        for _ in range(50):  # let objects settle on the table before the first frame
            mujoco.mj_step(m, d)
        self._rest_z = {n: float(d.xpos[self._body[n]][2]) for n in self._obj_qadr}
        self.t = 0
        self._stages = Outcome(rubric=self.task.rubric)
        return self.observe()

    def step(self, action: np.ndarray, render: bool = True) -> Observation:
        """Apply one action (7 joint targets + gripper value) for one control period and observe (``render=False``:
        no images, which is most of a step's cost; the physics and the outcome are the same)."""
        if self.seed is None:
            raise RuntimeError("call reset(seed) before step()")
        return self._apply(self.embodiment.check_actions(action, field_name="action")[0], render)

    def _apply(self, a: np.ndarray, render: bool) -> Observation:
        """``step`` of a validated action."""
        target = np.concatenate([a[:7], [a[7] * FINGER_OPEN]])
        start = self._ctrl
        n = self.config.substeps
        m, d = self.model, self.data
        for k in range(1, n + 1):  # linear interpolation of the set-point within the control period
            d.ctrl[:] = start + (target - start) * (k / n)
            mujoco.mj_step(m, d)
        self._ctrl = target
        self.t += 1
        self._update_stages()
        return self.observe(render)

    def step_chunk(self, actions: np.ndarray | ActionChunk, render: np.ndarray | None = None) -> list[Observation]:
        """Step through ``actions`` [T, 8] (an ``ActionChunk`` is trusted: it was validated where it came in);
        ``render`` (bool [T]) picks the steps that render images."""
        chunk = ActionChunk.check(actions, self.embodiment, "actions").actions
        if render is not None and len(render) != len(chunk):
            raise ValueError(f"render: {len(render)} flags for {len(chunk)} actions")
        if len(chunk) and self.seed is None:
            raise RuntimeError("call reset(seed) before step()")
        return [self._apply(a, True if render is None else bool(render[t])) for t, a in enumerate(chunk)]

    @property
    def done(self) -> bool:
        return self.t >= self.task.episode_steps

    # -- observation -----------------------------------------------------------------------------------------
    def state(self) -> np.ndarray:
        d = self.data
        grip = float(np.clip(d.qpos[self._finger_qadr] / FINGER_OPEN, 0.0, 1.0))
        return np.concatenate([d.qpos[self._arm_qadr], [grip]]).astype(np.float32)

    def render(self) -> dict[str, np.ndarray]:
        if self._renderer is None:
            return {}
        out = {}
        for cam in self.config.cameras:
            self._renderer.update_scene(self.data, camera=cam)
            out[cam] = self._renderer.render().copy()
        return out

    def observe(self, render: bool = True) -> Observation:
        images = self.render() if render else {}
        return Observation(images, self.state(), self.task.instruction, self.t, {"outcome": self.outcome()})

    def object_pose(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """Position and 3×3 rotation of an object's body in the robot base (= world) frame."""
        b = self._body[name]
        return self.data.xpos[b].copy(), self.data.xmat[b].reshape(3, 3).copy()

    def tcp_position(self) -> np.ndarray:
        return self.data.site_xpos[self._tcp].copy()

    # -- judging ---------------------------------------------------------------------------------------------
    def _touching(self, obj: str) -> tuple[bool, bool]:
        """(any robot geom touches obj, both fingers touch obj)."""
        d, b = self.data, self._body[obj]
        robot = left = right = False
        lf = self.model.body("panda_leftfinger").id
        for i in range(d.ncon):
            c = d.contact[i]
            g1, g2 = c.geom1, c.geom2
            for mine, other in ((g1, g2), (g2, g1)):
                if self._geom_body[other] != b or mine not in self._robot_geoms:
                    continue
                robot = True
                if mine in self._finger_geoms:
                    if self._geom_body[mine] == lf:
                        left = True
                    else:
                        right = True
        return robot, left and right

    def grasped(self, obj: str) -> bool:
        """Held between both fingers and off the table."""
        _, both = self._touching(obj)
        return both and self.data.xpos[self._body[obj]][2] > self._rest_z[obj] + 0.01

    def _update_stages(self) -> None:
        task, st = self.task, self._stages.stages
        dst = self._dest_position()
        for src in task.sources:
            p = self.data.xpos[self._body[src]]
            if np.linalg.norm(self.tcp_position() - p) < 0.05:
                st["reach_source"] = True
            touching, both = self._touching(src)
            if task.kind == "push":
                held = touching
            else:
                held = both and p[2] > self._rest_z[src] + 0.01
            if held:
                st["grasp"] = True
            if st["grasp"] and (held or task.kind == "push") and source_near_destination(task, p, dst):
                st["reach_destination"] = True
        st["complete"] = self._complete()

    def _dest_position(self) -> np.ndarray:
        return self.data.xpos[self._body[self.task.destination]].copy()

    def _complete(self) -> bool:
        """Every source rests on the destination, released (no finger contact) — the final state decides."""
        dst = self._dest_position()
        for src in self.task.sources:
            p = self.data.xpos[self._body[src]]
            if not source_on_destination(self.task, p, dst):
                return False
            if self.task.kind != "push" and self._touching(src)[1]:
                return False
        return True

    def outcome(self) -> Outcome:
        out = Outcome(stages=dict(self._stages.stages), rubric=self.task.rubric)
        return out

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def __enter__(self) -> TwinEnv:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _stable_hash(s: str) -> int:
    """A process-independent hash (Python's ``hash`` of str is salted per process)."""
    h = 2166136261
    for ch in s.encode():
        h = ((h ^ ch) * 16777619) & 0xFFFFFFFF
    return h


def first_frames(task: str, seed: int, config: TwinConfig | None = None) -> dict[str, np.ndarray]:
    """The first observation of a task's scene (camera → [H, W, 3]): where every world-model episode starts, in the
    closed loop and in the service alike."""
    with TwinEnv(task, config or TwinConfig()) as env:
        return env.reset(seed).images

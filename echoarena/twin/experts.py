"""Scripted experts for the twin: Cartesian waypoints turned into joint targets with the project's IK.

They read simulator state (they are data generators, not the pixel-based reference policies of the arena) and
have skill knobs, so a generator can ask for successes and for realistic failures — a missed grasp, the wrong object,
a drop in transit, a placement off the plate, a slow arm that runs out of time, a shaky one.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import asdict, dataclass

import numpy as np

from echoarena.kinematics import Kinematics
from echoarena.twin.env import FINGER_OPEN, HOME_Q, TwinEnv
from echoarena.twin.scene import CUBE_HALF, OBJECTS
from echoarena.twin.tasks import WORKSPACE

__all__ = [
    "FAILURE_MODES",
    "RandomMotionExpert",
    "ScriptedExpert",
    "Segment",
    "Skill",
    "WaypointFollower",
    "sample_skill",
    "SPEEDS",
]

DOWN = np.diag([1.0, -1.0, -1.0])  # tool z pointing at the table, fingers closing along world y (yaw 0)
GRASP_Z = CUBE_HALF + 0.005  # tool-centre height when grasping a cube resting on the table
PUSH_Z = CUBE_HALF + 0.002  # tool-centre height when pushing a cube
CARRY_Z = 0.15
ABOVE_Z = 0.12


@dataclass(frozen=True)
class Skill:
    """How well the expert does its job. The defaults are a clean expert."""

    noise: float = 0.0  # std (rad) of a smoothed perturbation added to every joint target
    grasp_offset: float = 0.0  # metres of horizontal error in the grasp point
    place_offset: float = 0.0  # metres of horizontal error in the placing point
    speed: float = 1.0  # 1 = nominal; 0.5 takes twice as long (and may run out of time)
    wrong_target: bool = False  # handle the distractor instead of the source
    drop: bool = False  # open the gripper halfway through the transport

    def to_dict(self) -> dict:
        return asdict(self)


FAILURE_MODES = ("grasp_offset", "place_offset", "wrong_target", "drop", "slow", "shaky")


SPEEDS = (0.9, 1.2)  # the nominal speeds an episode's skill is drawn from (the "slow" failure mode: 0.35-0.55)


def sample_skill(rng: np.random.Generator, *, fail: bool, speeds: tuple[float, float] = SPEEDS) -> tuple[Skill, str]:
    """A clean-ish skill (``fail=False``) or one failure mode drawn uniformly (``fail=True``), with its name.

    ``speeds``: the range the nominal speed is drawn from. The default keeps every success quick, so a judge trained
    on such data learns that a late finish is a failure — and misses the successes of a policy that finishes late
    (the headline's slow servo); its data wants slower successes too."""
    base = dict(noise=float(rng.uniform(0.0, 0.004)), speed=float(rng.uniform(*speeds)))
    if not fail:
        return Skill(**base), "expert"
    mode = FAILURE_MODES[int(rng.integers(len(FAILURE_MODES)))]
    if mode == "grasp_offset":
        base["grasp_offset"] = float(rng.uniform(0.035, 0.06))
    elif mode == "place_offset":
        base["place_offset"] = float(rng.uniform(0.09, 0.14))
    elif mode == "wrong_target":
        base["wrong_target"] = True
    elif mode == "drop":
        base["drop"] = True
    elif mode == "slow":
        base["speed"] = float(rng.uniform(0.35, 0.55))
    elif mode == "shaky":
        base["noise"] = float(rng.uniform(0.04, 0.08))
    return Skill(**base), mode


def _rz(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _grasp_yaw(R: np.ndarray) -> float:
    """Yaw of a cube's faces folded into [-45°, 45°] (a cube looks the same every 90°)."""
    yaw = float(np.arctan2(R[1, 0], R[0, 0]))
    return (yaw + np.pi / 4) % (np.pi / 2) - np.pi / 4


@dataclass
class Segment:
    position: np.ndarray
    yaw: float
    gripper: float
    steps: int
    drop_midway: bool = False


class WaypointFollower:
    """Turns tool-centre waypoints into joint targets, one control step at a time."""

    def __init__(self, env: TwinEnv, skill: Skill, rng: np.random.Generator):
        self.env, self.skill, self.rng = env, skill, rng
        self.kin = Kinematics(env.embodiment)
        self.q = HOME_Q.copy()
        self.gripper = 1.0
        self.pos = self.kin.fk(np.r_[self.q, 1.0])[0][:3, 3]
        self.yaw = 0.0
        self._noise = np.zeros(7)
        self.lower, self.upper = env.lower[:7], env.upper[:7]

    def steps(self, seg: Segment) -> Iterator[np.ndarray]:
        n = max(1, int(round(seg.steps / max(self.skill.speed, 1e-3))))
        p0, y0, g0 = self.pos.copy(), self.yaw, self.gripper
        for k in range(1, n + 1):
            s = k / n
            s = 0.5 - 0.5 * np.cos(np.pi * s)  # ease in and out
            p = p0 + s * (seg.position - p0)
            yaw = y0 + s * (seg.yaw - y0)
            g = g0 + (seg.gripper - g0) * min(1.0, 2 * k / n)
            if seg.drop_midway and k >= n // 2:
                g = 1.0
            target = np.eye(4)
            target[:3, :3] = _rz(yaw) @ DOWN
            target[:3, 3] = p
            res = self.kin.ik(target, self.q, max_iters=60)
            self.q = res.q
            self.pos, self.yaw, self.gripper = p, yaw, g
            yield self._action()

    def hold(self) -> np.ndarray:
        return self._action()

    def _action(self) -> np.ndarray:
        if self.skill.noise > 0:
            self._noise = 0.8 * self._noise + self.skill.noise * 0.6 * self.rng.standard_normal(7)
        q = np.clip(self.q + self._noise, self.lower, self.upper)
        return np.concatenate([q, [np.clip(self.gripper, 0.0, 1.0)]])


class ScriptedExpert:
    """Solves the env's task with the given skill. Call :meth:`act` once per control step."""

    def __init__(self, env: TwinEnv, skill: Skill | None = None, seed: int = 0):
        self.env = env
        self.skill = skill or Skill()
        self.rng = np.random.default_rng(seed)
        self._follower = WaypointFollower(env, self.skill, self.rng)
        self._plan = self._actions()

    def act(self) -> np.ndarray:
        try:
            return next(self._plan)
        except StopIteration:
            return self._follower.hold()

    # -- planning ---------------------------------------------------------------------------------------------
    def _offset(self, size: float) -> np.ndarray:
        if size <= 0:
            return np.zeros(3)
        a = self.rng.uniform(0, 2 * np.pi)
        return np.array([np.cos(a), np.sin(a), 0.0]) * size

    def _actions(self) -> Iterator[np.ndarray]:
        task, f = self.env.task, self._follower
        sources = list(task.sources)
        if self.skill.wrong_target:
            sources = ["distractor"] + sources[1:]
        for k, src in enumerate(sources):
            if task.kind == "push":
                yield from self._push(src)
            else:
                # Several objects share the destination side by side (slots 7 cm apart across the plate).
                slot = np.array([0.0, (k - (len(sources) - 1) / 2) * 0.07, 0.0])
                yield from self._pick_and_place(src, slot)
        yield from f.steps(Segment(np.r_[f.pos[:2], CARRY_Z], f.yaw, f.gripper, 6))

    def _pick_and_place(self, src: str, slot: np.ndarray) -> Iterator[np.ndarray]:
        env, f, sk = self.env, self._follower, self.skill
        p, R = env.object_pose(src)
        yaw = _grasp_yaw(R) if OBJECTS[src].kind == "cube" else f.yaw
        grasp = p + self._offset(sk.grasp_offset)
        grasp_z = GRASP_Z if OBJECTS[src].kind == "cube" else p[2] + 0.005
        yield from f.steps(Segment(np.r_[grasp[:2], ABOVE_Z], yaw, 1.0, 14))
        yield from f.steps(Segment(np.r_[grasp[:2], grasp_z], yaw, 1.0, 8))
        yield from f.steps(Segment(np.r_[grasp[:2], grasp_z], yaw, 0.0, 4))
        yield from f.steps(Segment(np.r_[grasp[:2], CARRY_Z], yaw, 0.0, 7))
        dst, _ = env.object_pose(env.task.destination)  # where the destination is now, not where it started
        place = dst + slot + self._offset(sk.place_offset)
        if env.task.kind == "stack":
            place_z = dst[2] + 2 * CUBE_HALF + 0.008
        else:
            place_z = 0.012 + CUBE_HALF + 0.01
        yield from f.steps(Segment(np.r_[place[:2], CARRY_Z], yaw, 0.0, 14, drop_midway=sk.drop))
        yield from f.steps(Segment(np.r_[place[:2], place_z], yaw, f.gripper, 6))
        yield from f.steps(Segment(np.r_[place[:2], place_z], yaw, 1.0, 4))
        yield from f.steps(Segment(np.r_[place[:2], CARRY_Z], yaw, 1.0, 6))

    def _push(self, src: str) -> Iterator[np.ndarray]:
        env, f, sk = self.env, self._follower, self.skill
        p, _ = env.object_pose(src)
        dst, _ = env.object_pose(env.task.destination)
        d = dst[:2] - p[:2]
        u = d / max(np.linalg.norm(d), 1e-6)
        yaw = float(np.arctan2(u[1], u[0]))  # fingers across the push direction
        yaw = (yaw + np.pi / 2) % np.pi - np.pi / 2
        start = p[:2] - u * (CUBE_HALF + 0.04) + self._offset(sk.grasp_offset)[:2]
        end = dst[:2] - u * (CUBE_HALF + 0.008) + self._offset(sk.place_offset)[:2]
        n_push = int(np.ceil(np.linalg.norm(end - start) / 0.012))
        yield from f.steps(Segment(np.r_[start, ABOVE_Z], yaw, 0.0, 14))
        yield from f.steps(Segment(np.r_[start, PUSH_Z], yaw, 0.0, 8))
        yield from f.steps(Segment(np.r_[end, PUSH_Z], yaw, 0.0, n_push, drop_midway=False))
        yield from f.steps(Segment(np.r_[end - u * 0.03, ABOVE_Z], yaw, 0.0, 6))


class RandomMotionExpert:
    """Task-agnostic play: smooth motions between random tool poses over the table, sometimes down to an object,
    opening and closing the gripper at random — the ~1000 pre-training trajectories of EchoArena, supp. A.1."""

    def __init__(self, env: TwinEnv, seed: int = 0, noise: float = 0.0):
        self.env, self.noise = env, noise
        self.rng = np.random.default_rng(seed)
        self._follower = WaypointFollower(env, Skill(noise=noise), self.rng)
        self._plan = self._actions()

    def act(self) -> np.ndarray:
        return next(self._plan)

    def _actions(self) -> Iterator[np.ndarray]:
        f, rng, env = self._follower, self.rng, self.env
        objects = [n for n in env.task.objects if OBJECTS[n].kind != "target"]
        while True:
            if rng.random() < 0.35 and objects:
                p, R = env.object_pose(objects[int(rng.integers(len(objects)))])
                xy = p[:2] + rng.normal(0, 0.01, 2)
                z = float(rng.uniform(GRASP_Z, 0.06))
            else:
                xy = np.array(
                    [
                        rng.uniform(WORKSPACE["x"][0] - 0.06, WORKSPACE["x"][1] + 0.04),
                        rng.uniform(WORKSPACE["y"][0] - 0.04, WORKSPACE["y"][1] + 0.04),
                    ]
                )
                z = float(rng.uniform(0.03, 0.35))
            yaw = float(rng.uniform(-np.pi / 3, np.pi / 3))
            grip = f.gripper if rng.random() < 0.6 else float(rng.random() < 0.5)
            yield from f.steps(Segment(np.r_[xy, z], yaw, grip, int(rng.integers(6, 18))))


assert FINGER_OPEN > CUBE_HALF  # the open gripper is wider than a cube

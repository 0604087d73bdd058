"""Scripted visual-servo reference policies: find the objects in the camera frames, plan with IK, command joints.

They look only at pixels and at their own commanded joints, so they behave the same on twin frames and on frames a
world model generates — which is what makes their success rates comparable across the two. Each episode:

1. *Look*: from the first frames (arm at home), segment the task's objects by colour in the wrist view (and the side
   view as a fallback) and back-project each blob through the calibrated camera onto the table plane.
2. *Servo*: hovering above the source, look again with the wrist camera and correct the grasp point.
3. *Act*: descend, close, lift, carry to the destination, place (or push), lift — joint targets from damped-least-
   squares IK, a chunk of ``horizon`` targets per call.

Skill knobs make weaker policies: ``noise`` (rad, smoothed joint jitter), ``bias`` (m, a fixed error in every located
position), ``slowness`` (>1 takes longer and may run out of time), ``confusion`` (probability of going for the
distractor instead of the source), ``servo`` (whether step 2 happens) and ``pixel_noise`` (px, per localisation).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import asdict, dataclass, field

import numpy as np

from echoarena import robots
from echoarena.kinematics import Kinematics
from echoarena.twin.experts import ABOVE_Z, CARRY_Z, GRASP_Z, PUSH_Z, Segment, Skill, WaypointFollower
from echoarena.twin.scene import CUBE_HALF
from echoarena.twin.tasks import TASKS, WORKSPACE
from policies.base import PolicyObservation, PolicySpec
from policies.vision import CameraModel, find_blob, wrist_camera

__all__ = ["ServoSkill", "VisualServoPolicy"]

PLANE_Z = {"plate": 0.006, "target": 0.0}  # height of the visible top of each flat object; cubes: their centre


@dataclass(frozen=True)
class ServoSkill:
    noise: float = 0.0
    bias: float = 0.0
    slowness: float = 1.0
    confusion: float = 0.0
    servo: bool = True
    pixel_noise: float = 0.0

    def to_dict(self) -> dict:
        return asdict(self)


class _ArmFacade:
    """What the waypoint follower needs from an environment: the embodiment and its limits — no simulator state."""

    def __init__(self, emb: robots.Embodiment):
        self.embodiment = emb
        self.lower, self.upper = emb.action_bounds()


@dataclass
class _Scene:
    positions: dict[str, np.ndarray] = field(default_factory=dict)  # located object positions (world)
    yaws: dict[str, float] = field(default_factory=dict)


class VisualServoPolicy:
    """One episode's worth of state; create one per episode (``seed`` drives its noise and confusion)."""

    def __init__(self, skill: ServoSkill | None = None, seed: int = 0, horizon: int = 15, name: str = "servo"):
        self.skill = skill or ServoSkill()
        self.spec = PolicySpec(
            family="scripted",
            horizon=horizon,
            frames=1,
            views=("side", "wrist"),
            image_size=(128, 128),
            description=f"visual-servo reference policy {name}",
        )
        self.seed = seed
        self.emb = robots.get("panda")
        self.kin = Kinematics(self.emb)
        self.cam: CameraModel = wrist_camera(self.spec.image_size)
        self._obs: PolicyObservation | None = None

    # -- the Policy protocol ----------------------------------------------------------------------------------
    def reset(self, instruction: str) -> None:
        task = next((t for t in TASKS.values() if t.instruction == instruction), None)
        if task is None:
            raise ValueError(f"the visual-servo policy knows only the twin's tasks; got instruction {instruction!r}")
        self.task = task
        self.rng = np.random.default_rng([self.seed, 7919])
        self.follower = WaypointFollower(_ArmFacade(self.emb), Skill(noise=self.skill.noise), self.rng)
        self.follower.lower, self.follower.upper = self.emb.action_bounds()[0][:7], self.emb.action_bounds()[1][:7]
        self.bias = self.skill.bias * np.r_[np.cos(a := self.rng.uniform(0, 2 * np.pi)), np.sin(a), 0.0]
        self.confused = bool(self.rng.random() < self.skill.confusion)
        self.scene = _Scene()
        self._plan: Iterator[np.ndarray | None] | None = None

    def infer(self, obs: PolicyObservation) -> np.ndarray:
        self._obs = obs
        if self._plan is None:
            self._look(obs.state)
            self._plan = self._actions()
        out = []
        for a in self._plan:
            if a is None:  # a servo point: return what we have, so the next call sees the frame from here
                if out:
                    break
                continue
            out.append(a)
            if len(out) == self.spec.horizon:
                break
        else:  # the plan is done: hold for a whole chunk, as a learned policy would (not one step per call, which
            # costs a world model a full 15-frame round per action)
            while len(out) < self.spec.horizon:
                out.append(self.follower.hold())
        return np.stack(out)

    # -- perception ---------------------------------------------------------------------------------------------
    def _camera_pose(self, joints: np.ndarray) -> np.ndarray:
        hand = self.kin.link_poses(np.asarray(joints, np.float64)[None], ["panda_hand"], check=False)["panda_hand"][0]
        return hand @ self.cam.hand_from_camera

    def _locate(self, name: str, joints: np.ndarray) -> tuple[np.ndarray, float] | None:
        img = self._obs.frames["wrist"][-1]
        ignore = np.zeros(img.shape[:2], bool)
        ignore[:, : int(0.23 * img.shape[1])] = True  # the fingers occupy the left of the wrist view
        blob = find_blob(img, "target" if name == "target" else name, ignore)
        if blob is None:
            return None
        u, v = blob.u, blob.v
        if self.skill.pixel_noise > 0:
            u, v = u + self.rng.normal(0, self.skill.pixel_noise), v + self.rng.normal(0, self.skill.pixel_noise)
        z = PLANE_Z.get(name, CUBE_HALF)
        p = self.cam.to_plane(u, v, self._camera_pose(joints), z)
        if p is None:
            return None
        return p + self.bias, blob.angle

    def _look(self, joints: np.ndarray) -> None:
        for name in self.task.objects:
            if name == "distractor":
                continue
            hit = self._locate(name, joints)
            if hit is not None:
                self.scene.positions[name] = hit[0]
        if self.confused or any(s not in self.scene.positions for s in self.task.sources):
            # Confused (or blind to the source): go for the largest blob of a colour that is not the task's.
            spot = np.array([np.mean(WORKSPACE["x"]), np.mean(WORKSPACE["y"]), CUBE_HALF])
            for s in self.task.sources:
                self.scene.positions.setdefault(s, spot + self.rng.normal(0, 0.05, 3) * np.r_[1, 1, 0])
            if self.confused:
                s = self.task.sources[0]
                self.scene.positions[s] = self.scene.positions[s] + np.r_[self.rng.normal(0, 0.08, 2), 0.0]
        dst = self.task.destination
        if dst not in self.scene.positions:
            self.scene.positions[dst] = np.array([np.mean(WORKSPACE["x"]), 0.0, PLANE_Z.get(dst, CUBE_HALF)])

    # -- acting -------------------------------------------------------------------------------------------------
    def _steps(self, seg: Segment) -> Iterator[np.ndarray]:
        seg.steps = max(1, int(round(seg.steps * self.skill.slowness)))
        yield from self.follower.steps(seg)

    def _actions(self) -> Iterator[np.ndarray | None]:
        task, f = self.task, self.follower
        for k, src in enumerate(task.sources):
            if task.kind == "push":
                yield from self._push(src)
            else:
                slot = np.array([0.0, (k - (len(task.sources) - 1) / 2) * 0.07, 0.0])
                yield from self._pick_and_place(src, slot)
        yield from self._steps(Segment(np.r_[f.pos[:2], CARRY_Z], f.yaw, f.gripper, 6))

    def _servo(self, name: str) -> Iterator[None]:
        """Hover, look down with the wrist camera, and correct the object's located position."""
        if not self.skill.servo:
            return
        yield None
        hit = self._locate(name, self._obs.state)
        if hit is not None and np.linalg.norm(hit[0][:2] - self.scene.positions[name][:2]) < 0.08:
            self.scene.positions[name] = hit[0]

    def _pick_and_place(self, src: str, slot: np.ndarray) -> Iterator[np.ndarray | None]:
        f = self.follower
        p = self.scene.positions[src]
        yield from self._steps(Segment(np.r_[p[:2] + np.r_[-0.07, 0.0], ABOVE_Z + 0.05], 0.0, 1.0, 14))
        yield from self._servo(src)
        p = self.scene.positions[src]
        yield from self._steps(Segment(np.r_[p[:2], ABOVE_Z], 0.0, 1.0, 6))
        yield from self._steps(Segment(np.r_[p[:2], GRASP_Z], 0.0, 1.0, 8))
        yield from self._steps(Segment(np.r_[p[:2], GRASP_Z], 0.0, 0.0, 4))
        yield from self._steps(Segment(np.r_[p[:2], CARRY_Z], 0.0, 0.0, 7))
        dst = self.scene.positions[self.task.destination]
        place = dst + slot
        place_z = dst[2] + CUBE_HALF + 2 * CUBE_HALF + 0.008 if self.task.kind == "stack" else 0.012 + CUBE_HALF + 0.01
        yield from self._steps(Segment(np.r_[place[:2], CARRY_Z], 0.0, 0.0, 14))
        yield from self._steps(Segment(np.r_[place[:2], place_z], 0.0, f.gripper, 6))
        yield from self._steps(Segment(np.r_[place[:2], place_z], 0.0, 1.0, 4))
        yield from self._steps(Segment(np.r_[place[:2], CARRY_Z], 0.0, 1.0, 6))

    def _push(self, src: str) -> Iterator[np.ndarray | None]:
        f = self.follower
        p = self.scene.positions[src]
        yield from self._steps(Segment(np.r_[p[:2] + np.r_[-0.07, 0.0], ABOVE_Z + 0.05], 0.0, 0.0, 12))
        yield from self._servo(src)
        p = self.scene.positions[src]
        dst = self.scene.positions[self.task.destination]
        d = dst[:2] - p[:2]
        u = d / max(np.linalg.norm(d), 1e-6)
        yaw = float((np.arctan2(u[1], u[0]) + np.pi / 2) % np.pi - np.pi / 2)
        start = p[:2] - u * (CUBE_HALF + 0.04)
        end = dst[:2] - u * (CUBE_HALF + 0.008)
        n_push = int(np.ceil(np.linalg.norm(end - start) / 0.012))
        yield from self._steps(Segment(np.r_[start, ABOVE_Z], yaw, 0.0, 8))
        yield from self._steps(Segment(np.r_[start, PUSH_Z], yaw, 0.0, 8))
        yield from self._steps(Segment(np.r_[end, PUSH_Z], yaw, 0.0, n_push))
        yield from self._steps(Segment(np.r_[end - u * 0.03, ABOVE_Z], yaw, 0.0, 6))
        del f

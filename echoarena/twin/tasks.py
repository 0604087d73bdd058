"""Twin tasks: instruction, objects, seeded layouts, and the rubrics computed from simulator state.

Every task is scored with the same four latched stages (EchoArena's Franka-Real): reach the source, grasp it (for the
push task: touch it), bring it to the destination, complete. The three rubrics of the paper's settings are views of
those stages: ``franka4`` (0.25 per stage), ``grasp_success`` (Simpler: partial = grasp, success = complete) and
``binary`` (RoboTwin).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from echoarena.twin.scene import CUBE_HALF, PLATE_RADIUS, TARGET_HALF

__all__ = ["Task", "TASKS", "get_task", "Outcome", "RUBRICS", "WORKSPACE", "DISTRACTOR_COLOURS"]

# Reachable, camera-visible table area in the robot base frame (metres).
WORKSPACE = {"x": (0.38, 0.62), "y": (-0.18, 0.18)}
DISTRACTOR_COLOURS = {
    "purple": (0.6, 0.3, 0.7, 1.0),
    "cyan": (0.1, 0.75, 0.8, 1.0),
    "pink": (0.95, 0.55, 0.7, 1.0),
    "grey": (0.5, 0.5, 0.5, 1.0),
    "black": (0.1, 0.1, 0.1, 1.0),
}
RUBRICS = ("franka4", "grasp_success", "binary")
STAGES = ("reach_source", "grasp", "reach_destination", "complete")


@dataclass(frozen=True)
class Task:
    name: str
    instruction: str
    sources: tuple[str, ...]  # objects to move, in the order the expert handles them
    destination: str  # an object ("plate", "yellow_cube") or the "target" marker
    kind: str  # "place" (pick and place), "stack", "push"
    episode_steps: int  # fixed episode length at the control rate (a multiple of the world model's 15-frame round)
    extra_objects: tuple[str, ...] = ()
    rubric: str = "franka4"

    @property
    def objects(self) -> tuple[str, ...]:
        return tuple(dict.fromkeys(self.sources + (self.destination,) + self.extra_objects + ("distractor",)))

    def sample_layout(self, rng: np.random.Generator) -> dict:
        """Object poses ``{name: (x, y, yaw)}`` and the distractor's colour, all drawn from ``rng``."""
        names = list(self.objects)
        small = 1.5 * CUBE_HALF  # cubes and the distractor
        radius = {n: (PLATE_RADIUS if n == "plate" else TARGET_HALF * 1.2 if n == "target" else small) for n in names}
        for _ in range(1000):
            poses: dict[str, tuple[float, float, float]] = {}
            ok = True
            for n in names:
                for _ in range(200):
                    x = rng.uniform(*WORKSPACE["x"])
                    y = rng.uniform(*WORKSPACE["y"])
                    if all(np.hypot(x - p[0], y - p[1]) > radius[n] + radius[m] + 0.035 for m, p in poses.items()):
                        poses[n] = (float(x), float(y), float(rng.uniform(-np.pi / 4, np.pi / 4)))
                        break
                else:
                    ok = False
                    break
            # Sources start well away from their destination, so nothing is complete at t = 0.
            if ok and all(
                np.hypot(poses[s][0] - poses[self.destination][0], poses[s][1] - poses[self.destination][1]) > 0.14
                for s in self.sources
            ):
                colour = list(DISTRACTOR_COLOURS)[int(rng.integers(len(DISTRACTOR_COLOURS)))]
                return {"poses": poses, "distractor_colour": colour}
        raise RuntimeError(f"could not place the objects of task {self.name!r}")


@dataclass
class Outcome:
    """The judge's verdict from simulator state: latched stages and the three rubrics' scores."""

    stages: dict[str, bool] = field(default_factory=lambda: dict.fromkeys(STAGES, False))
    rubric: str = "franka4"

    @property
    def success(self) -> bool:
        return self.stages["complete"]

    @property
    def partial_credit(self) -> float:
        """Franka-Real: 0.25 for each stage reached (additive, as in EchoArena, supp. B.2)."""
        return 0.25 * sum(self.stages[s] for s in STAGES)

    def score(self, rubric: str | None = None) -> float:
        rubric = rubric or self.rubric
        if rubric == "franka4":
            return self.partial_credit
        if rubric == "grasp_success":
            return 1.0 if self.success else 0.5 if self.stages["grasp"] else 0.0
        if rubric == "binary":
            return float(self.success)
        raise ValueError(f"unknown rubric {rubric!r}; use one of {', '.join(RUBRICS)}")

    def to_dict(self) -> dict:
        return {
            "success": self.success,
            "partial_credit": self.partial_credit,
            "grasped": self.stages["grasp"],
            "stages": dict(self.stages),
            "rubric": self.rubric,
            "scores": {r: self.score(r) for r in RUBRICS},
        }


def _task_list() -> list[Task]:
    return [
        Task("pick_place_red", "put the red cube on the plate", ("red_cube",), "plate", "place", 75),
        Task(
            "stack_green_yellow", "stack the green cube on the yellow cube", ("green_cube",), "yellow_cube", "stack", 75
        ),
        Task("push_blue_target", "push the blue cube onto the orange target", ("blue_cube",), "target", "push", 60),
        Task(
            "both_cubes_plate",
            "put the red cube and the green cube on the plate",
            ("red_cube", "green_cube"),
            "plate",
            "place",
            135,
        ),
    ]


TASKS: dict[str, Task] = {t.name: t for t in _task_list()}


def get_task(name: str) -> Task:
    if name not in TASKS:
        raise KeyError(f"unknown task {name!r}; known tasks: {', '.join(TASKS)} (see `echoarena twin tasks`)")
    return TASKS[name]


def source_on_destination(task: Task, src_pos: np.ndarray, dst_pos: np.ndarray) -> bool:
    """Geometric test that ``src`` rests on/in the destination (positions of body centres)."""
    dxy = float(np.hypot(*(src_pos[:2] - dst_pos[:2])))
    if task.kind == "place":
        return dxy < PLATE_RADIUS - 0.01 and abs(src_pos[2] - (0.012 + CUBE_HALF)) < 0.012
    if task.kind == "stack":
        return dxy < 1.1 * CUBE_HALF and abs(src_pos[2] - (dst_pos[2] + 2 * CUBE_HALF)) < 0.012
    if task.kind == "push":
        inside = abs(src_pos[0] - dst_pos[0]) < TARGET_HALF and abs(src_pos[1] - dst_pos[1]) < TARGET_HALF
        return inside and src_pos[2] < CUBE_HALF + 0.01
    raise ValueError(task.kind)


def source_near_destination(task: Task, src_pos: np.ndarray, dst_pos: np.ndarray) -> bool:
    """The "reach destination" stage: the source has been brought over (or next to) the destination."""
    dxy = float(np.hypot(*(src_pos[:2] - dst_pos[:2])))
    if task.kind == "push":
        return dxy < TARGET_HALF + 0.04
    return dxy < (PLATE_RADIUS if task.kind == "place" else 0.04)

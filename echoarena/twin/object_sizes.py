"""How large the task objects appear in each camera: the checkable claim behind the twin's framing.

A world model, its codec and a frame judge can only keep what the pictures show. The measure is strict: MuJoCo's
segmentation render gives each object's own pixels (occlusion included), and an object's *span* is the shorter side
of their bounding box — a cube 4 px tall and 20 px wide spans 4 px. The side view is measured on the scenes as they
start (the layouts a seed draws); the wrist view where it matters, as the scripted expert's tool comes within
``APPROACH_M`` of the object it is about to grasp or push.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["ObjectSize", "measure_object_sizes", "object_span", "APPROACH_M"]

APPROACH_M = 0.08  # tool-centre distance to the object at which the wrist view is measured


@dataclass(frozen=True)
class ObjectSize:
    task: str
    camera: str
    obj: str
    spans: tuple[int, ...]  # one per measured scene, pixels (0 = not visible)
    edge_share: float  # share of scenes where the object touches the frame's border (partly outside)

    @property
    def min(self) -> int:
        return int(min(self.spans))

    @property
    def median(self) -> float:
        return float(np.median(self.spans))

    def to_dict(self) -> dict:
        return {
            "task": self.task,
            "camera": self.camera,
            "object": self.obj,
            "scenes": len(self.spans),
            "min_px": self.min,
            "median_px": self.median,
            "edge_share": round(self.edge_share, 3),
        }


def object_span(mask: np.ndarray) -> tuple[int, bool]:
    """(shorter side of the mask's bounding box in pixels, whether it touches the image border)."""
    ys, xs = np.nonzero(mask)
    if len(ys) == 0:
        return 0, False
    h, w = mask.shape
    span = int(min(ys.max() - ys.min() + 1, xs.max() - xs.min() + 1))
    return span, bool(ys.min() == 0 or xs.min() == 0 or ys.max() == h - 1 or xs.max() == w - 1)


def measure_object_sizes(
    tasks: list[str], seeds: list[int], image_size: tuple[int, int] | None = None
) -> list[ObjectSize]:
    """Spans of every task object (the distractor left out) in the side view at the start of each seed's scene,
    and of each source in the wrist view as the expert's tool comes within ``APPROACH_M`` of it."""
    from echoarena.twin.env import TwinConfig, TwinEnv  # before mujoco: it picks the offscreen GL backend
    from echoarena.twin.experts import ScriptedExpert, Skill

    cfg = TwinConfig() if image_size is None else TwinConfig(image_size=tuple(image_size))
    import mujoco

    out: list[ObjectSize] = []
    for task in tasks:
        with TwinEnv(task, cfg) as env:
            m = env.model
            seg = mujoco.Renderer(m, *cfg.image_size)
            seg.enable_segmentation_rendering()
            geom = {n: m.geom(f"{n}_geom").id for n in env.task.objects if n != "distractor"}
            found: dict[tuple[str, str], list[tuple[int, bool]]] = {}

            def shot(camera: str, names, _seg=seg, _geom=geom, _found=found, _env=env) -> None:
                _seg.update_scene(_env.data, camera=camera)
                ids = _seg.render()
                for n in names:
                    mask = (ids[..., 0] == _geom[n]) & (ids[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM))
                    _found.setdefault((camera, n), []).append(object_span(mask))

            for seed in seeds:
                env.reset(seed)
                shot("side", geom)
                expert = ScriptedExpert(env, Skill(), seed=seed)
                pending = list(env.task.sources)
                for _ in range(env.task.episode_steps):
                    if not pending:
                        break
                    env.step(expert.act(), render=False)
                    src_pos, _ = env.object_pose(pending[0])
                    if np.linalg.norm(env.tcp_position() - src_pos) < APPROACH_M:
                        shot("wrist", [pending.pop(0)])
            seg.close()
        for (camera, n), spans in found.items():
            out.append(ObjectSize(task, camera, n, tuple(s for s, _ in spans), float(np.mean([e for _, e in spans]))))
    return out

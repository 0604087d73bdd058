"""RDT adapter: the arena's observation ↔ RDT-1B's unified 128-d vector and its six-image order.

RDT's ``step(proprio, images, text_embeds)`` takes the proprioception as the unified vector (right arm joints 0–9,
gripper 10, end-effector xyz 30–32 and 6D rotation 33–38, the left arm at +50; a single arm fills the right-arm
channel), six images ``[ext_{t-1}, right_wrist_{t-1}, left_wrist_{t-1}, ext_t, right_wrist_t, left_wrist_t]`` (None
where the robot has no such camera, which RDT fills with background), and a text embedding; it returns a chunk of
actions in the robot's own layout (``[1, T, dof]``) or in the unified layout (``[1, T, 128]``), mapped back here.

``model`` is anything with that ``step`` — the released RDT-1B (``scripts/agilex_model.py``'s ``RoboticDiffusion
Transformer`` wrapper), loaded by the user from a local folder; ``text_encoder(instruction) -> embeds`` likewise
(T5-XXL for the release). Nothing is downloaded here.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from echoarena import robots
from echoarena.kinematics import Kinematics
from echoarena.unified_vector import UNIFIED_DIM, from_unified, to_unified
from policies.base import PolicyError, PolicyObservation, PolicySpec, family_spec

__all__ = ["RDTPolicy", "rdt_images"]

SLOTS = ("exterior", "right_wrist", "left_wrist")


def rdt_images(obs: PolicyObservation, camera_slots: dict[str, str]) -> list[np.ndarray | None]:
    """The six images in RDT's order; ``camera_slots`` maps an RDT slot to one of the arena's views."""
    out: list[np.ndarray | None] = []
    for k in (-2, -1):  # t-1, then t
        for slot in SLOTS:
            view = camera_slots.get(slot)
            if view is None or not obs.view_mask.get(view, view in obs.frames) or view not in obs.frames:
                out.append(None)
            else:
                frames = obs.frames[view]
                out.append(frames[max(0, len(frames) + k)] if len(frames) >= 1 else None)
    return out


class RDTPolicy:
    def __init__(
        self,
        model,
        embodiment: str = "panda",
        camera_slots: dict[str, str] | None = None,
        text_encoder: Callable[[str], np.ndarray] | None = None,
        horizon: int = 15,
    ):
        self.model, self.emb = model, robots.get(embodiment)
        self.slots = camera_slots or {"exterior": "side", "right_wrist": "wrist"}
        views = tuple(dict.fromkeys(v for v in self.slots.values()))
        self.spec: PolicySpec = family_spec("rdt", horizon=horizon, views=views, embodiment=embodiment, state="joints")
        self.text_encoder = text_encoder
        self.kin = Kinematics(self.emb)
        self._text = None

    def reset(self, instruction: str) -> None:
        self._text = self.text_encoder(instruction) if self.text_encoder else None

    def infer(self, obs: PolicyObservation) -> np.ndarray:
        joints = np.asarray(obs.state, np.float64)
        proprio, mask = to_unified(self.emb, joints[None], self.kin.fk_all(joints[None], check=False))
        self.state_mask = mask  # which unified channels are real, for models that take RDT's state mask
        images = rdt_images(obs, self.slots)
        out = np.asarray(self.model.step(proprio[None].astype(np.float32), images, self._text))
        if out.ndim != 3 or out.shape[0] != 1:
            raise PolicyError(f"RDT step returned shape {list(out.shape)}; expected [1, T, dof] or [1, T, 128]")
        chunk = out[0]
        if chunk.shape[1] == UNIFIED_DIM:
            chunk = from_unified(self.emb, chunk)
        elif chunk.shape[1] != self.emb.action_dim:
            raise PolicyError(
                f"RDT step returned {chunk.shape[1]} channels; {self.emb.name} needs "
                f"{self.emb.action_dim} (or the 128-d unified vector)"
            )
        return chunk[: self.spec.horizon]

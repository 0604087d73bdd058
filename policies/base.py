"""The policy side of the arena: what a policy declares (``PolicySpec``), what it sees and what it must return.

A policy is an object with ``spec``, ``reset(instruction)`` and ``infer(obs) -> [H, action_dim]`` joint targets —
the shape LeRobot's ``select_action``/``predict_action_chunk`` and openpi's ``infer`` share. The arena, not the
policy, keeps history: ``obs.frames[view]`` already holds the last ``spec.frames`` frames of each view the spec asks
for (oldest first); a view the embodiment lacks arrives zero-filled with ``obs.view_mask[view] = False`` (the VITA
input protocol).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

__all__ = ["FAMILIES", "Policy", "PolicyError", "PolicyObservation", "PolicySpec", "family_spec"]


class PolicyError(RuntimeError):
    """A policy broke its contract (shape, NaN, limits, timeout, transport): recorded for its episode, batch goes on."""


@dataclass(frozen=True)
class PolicySpec:
    family: str  # dp | act | rdt | pi0 | pi05 | scripted | ...
    horizon: int = 15  # H joint targets per call
    frames: int = 1  # f: frames of history per view
    views: tuple[str, ...] = ("side", "wrist")  # v: the cameras the policy expects, in its order
    image_size: tuple[int, int] = (96, 96)  # (height, width) the policy wants; the arena resizes
    embodiment: str = "panda"  # whose joint layout the actions follow
    state: str = "joints"  # proprioception layout: "joints" (the embodiment's action layout) or "unified128"
    description: str = ""

    def __post_init__(self) -> None:
        if self.horizon < 1:
            raise ValueError(f"PolicySpec.horizon must be at least 1, got {self.horizon}")
        if self.frames < 1:
            raise ValueError(f"PolicySpec.frames must be at least 1, got {self.frames}")
        if not self.views:
            raise ValueError("PolicySpec.views: a policy must look at one view at least")
        if self.state not in ("joints", "unified128"):
            raise ValueError(f"PolicySpec.state {self.state!r}: choose 'joints' or 'unified128'")

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class PolicyObservation:
    frames: dict[str, np.ndarray]  # view → uint8 [f, H, W, 3], oldest first
    state: np.ndarray  # the embodiment's joint vector (or the 128-d unified vector, per spec.state)
    instruction: str
    step: int  # control steps executed so far in the episode
    view_mask: dict[str, bool] = field(default_factory=dict)
    state_mask: np.ndarray | None = None  # for unified128: which channels are real


@runtime_checkable
class Policy(Protocol):
    spec: PolicySpec

    def reset(self, instruction: str) -> None: ...

    def infer(self, obs: PolicyObservation) -> np.ndarray: ...


# Families and their action horizons (EchoArena supp. Table 2): 15 unless a released checkpoint keeps its own
# on RoboTwin.
FAMILIES: dict[str, dict] = {
    "dp": {"horizon": 15, "robotwin_horizon": 15, "frames": 2, "name": "Diffusion Policy"},
    "act": {"horizon": 15, "robotwin_horizon": 45, "frames": 1, "name": "ACT"},
    "rdt": {"horizon": 15, "robotwin_horizon": 60, "frames": 2, "name": "RDT-1B"},
    "pi0": {"horizon": 15, "robotwin_horizon": 50, "frames": 1, "name": "π0"},
    "pi05": {"horizon": 15, "robotwin_horizon": 15, "frames": 1, "name": "π0.5"},
}


def family_spec(family: str, setting: str = "twin", **overrides) -> PolicySpec:
    """The spec a family gets in a setting (``robotwin`` keeps the released checkpoints' native horizons)."""
    if family not in FAMILIES:
        raise ValueError(f"policy family {family!r} is unknown; choose one of {', '.join(FAMILIES)}")
    f = FAMILIES[family]
    kw = {
        "family": family,
        "horizon": f["robotwin_horizon"] if setting == "robotwin" else f["horizon"],
        "frames": f["frames"],
        "description": f["name"],
    }
    if family == "rdt":
        kw["state"] = "unified128"
    kw.update(overrides)
    return PolicySpec(**kw)

"""Policy observations on the wire: the layouts the openpi websocket and the HTTP policy transports send.

``echoarena`` is the arena's own observation, lossless; ``droid`` is DROID's field names with the latest frame of two
views (``policies/openpi.py`` documents both). Both transports share these so a server built on one reads the other.
"""

from __future__ import annotations

import numpy as np

from policies.base import PolicyObservation

__all__ = ["OBS_FORMATS", "obs_from_wire", "obs_to_wire"]

OBS_FORMATS = ("echoarena", "droid")


def obs_to_wire(obs: PolicyObservation, fmt: str, seed: int) -> dict:
    """The client side: an observation in the ``fmt`` layout, ready for ``packb``."""
    if fmt == "echoarena":
        return {
            "images": obs.frames,
            "image_masks": obs.view_mask,
            "state": np.asarray(obs.state, np.float64),
            "prompt": obs.instruction,
            "step": obs.step,
            "episode_seed": seed,
        }
    if fmt == "droid":
        views = list(obs.frames)
        return {
            "observation/exterior_image_1_left": obs.frames[views[0]][-1],
            "observation/wrist_image_left": obs.frames[views[-1]][-1],
            "observation/joint_position": np.asarray(obs.state[:7], np.float64),
            "observation/gripper_position": np.asarray([1.0 - obs.state[7]], np.float64),
            "prompt": obs.instruction,
        }
    raise ValueError(f"obs_format {fmt!r} is unknown; choose one of {', '.join(OBS_FORMATS)}")


def obs_from_wire(d: dict) -> tuple[PolicyObservation, int]:
    """The server side of the ``echoarena`` layout."""
    try:
        frames = {k: np.asarray(v) for k, v in d["images"].items()}
        obs = PolicyObservation(
            frames,
            np.asarray(d["state"], np.float64),
            str(d["prompt"]),
            int(d["step"]),
            {k: bool(v) for k, v in d.get("image_masks", {}).items()},
        )
        return obs, int(d.get("episode_seed", 0))
    except (KeyError, TypeError, AttributeError) as e:
        raise ValueError(f"observation is missing or mistypes a field of the echoarena layout: {e!r}") from None

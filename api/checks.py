"""What a valid body still has to agree with: the model it names, the model's cameras, image size and action space.

The schemas check a body's shape; these check it against the world model it is for, each a 4xx naming the field.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from api.engine import Engine
from api.errors import ApiError
from echoarena.chunks import ActionChunk

__all__ = ["find_model", "check_chunk", "check_joints", "check_frames"]


def find_model(engine: Engine, model_id: str | None, field_name: str = "body.model") -> tuple[str, Any]:
    """The model a request names (the default if none): its id and the model; 404 if it is not served."""
    mid = model_id or engine.default
    if mid not in engine.models:
        raise ApiError(404, f"unknown model {mid!r}; GET /v1/models lists {sorted(engine.models)}", field_name)
    return mid, engine.models[mid]


def check_chunk(wm, actions: np.ndarray, max_chunk: int, field_name: str = "body.actions") -> ActionChunk:
    """A joint chunk of 1 to ``max_chunk`` actions within the embodiment's limits: validated here, where it enters
    the service, and trusted by the world model and the episode log after."""
    if actions.shape[0] < 1:
        raise ApiError(422, "actions is empty; send at least one joint target", field_name)
    if actions.shape[0] > max_chunk:
        raise ApiError(
            422,
            f"a chunk of {actions.shape[0]} actions is over the limit of {max_chunk}; split it into several steps",
            field_name,
        )
    try:
        return ActionChunk.check(actions, wm.embodiment, "actions")
    except ValueError as e:
        raise ApiError(422, str(e), field_name) from None


def check_joints(wm, joints: np.ndarray | None) -> np.ndarray:
    """The joints an episode starts from: the twin's start pose if absent."""
    from echoarena.twin.env import START_JOINTS

    if joints is None:
        return START_JOINTS.copy()
    try:
        return wm.embodiment.check_actions(joints, "joints")[0]
    except ValueError as e:
        raise ApiError(422, str(e), "body.joints") from None


def check_frames(wm, frames: dict[str, np.ndarray], field_name: str = "body.frames") -> dict[str, np.ndarray]:
    """One frame of exactly the model's cameras, each at its image size."""
    missing = [c for c in wm.cameras if c not in frames]
    extra = [c for c in frames if c not in wm.cameras]
    if missing or extra:
        raise ApiError(422, f"cameras {sorted(frames)}: this model needs exactly {wm.cameras}", field_name)
    H, W = wm.image_size
    for c, f in frames.items():
        if f.shape != (H, W, 3):
            raise ApiError(
                422,
                f"image is {f.shape[1]}x{f.shape[0]}; this model needs {W}x{H} (width x height)",
                f"{field_name}.{c}",
            )
    return frames

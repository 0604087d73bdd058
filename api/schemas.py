"""Request and response bodies of the service, as pydantic models (so the OpenAPI page documents them).

Two encodings carry the same models. JSON (the default): images are ``{"format": "png"|"jpeg", "data": base64}``
and numbers are plain lists. msgpack-numpy (``Content-Type`` / ``Accept: application/msgpack``, openpi's wire format):
images are uint8 arrays ``[H, W, 3]`` (or ``[T, H, W, 3]`` per view) and number grids are arrays, with no image codec
on either side — the fast path for policy clients. Validation is the same for both: a bad field is a 422 naming it.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, PlainSerializer, ValidationInfo, WithJsonSchema

from echoarena_client.images import MAX_REQUEST_PIXELS, ImagePayload, decode_image, encode_image

__all__ = [
    "ImagePayload",
    "Image",
    "Frames",
    "Actions",
    "ErrorBody",
    "RolloutRequest",
    "RolloutResponse",
    "SessionCreate",
    "SessionInfo",
    "StepRequest",
    "StepResponse",
    "CloseRequest",
    "EpisodeInfo",
    "ModelInfo",
    "encode_image",
    "decode_image",
    "MAX_REQUEST_PIXELS",
]


def _validate_image(value: Any, info: ValidationInfo) -> np.ndarray:
    return decode_image(value, info.context)


_IMAGE_SCHEMA = ImagePayload.model_json_schema()
_IMAGE_SCHEMA.pop("title", None)

Image = Annotated[
    Any,
    BeforeValidator(_validate_image),
    WithJsonSchema({**_IMAGE_SCHEMA, "description": "an image: PNG/JPEG base64 in JSON, uint8 [H, W, 3] in msgpack"}),
]


def _decode_frames(value: Any, info: ValidationInfo) -> list[np.ndarray]:
    """A view's frames: a list of images, or (msgpack) one uint8 array [T, H, W, 3]."""
    if isinstance(value, np.ndarray) and value.ndim == 4:
        return [decode_image(v, info.context) for v in value]
    if not isinstance(value, list | tuple):
        raise ValueError("a view's frames are a list of images (or a uint8 array [T, H, W, 3] in msgpack)")
    return [decode_image(v, info.context) for v in value]


Frames = Annotated[
    Any,
    BeforeValidator(_decode_frames),
    WithJsonSchema({"type": "array", "items": _IMAGE_SCHEMA, "description": "one view's frames, in time order"}),
]


def _to_grid(value: Any, what: str) -> np.ndarray:
    if isinstance(value, list | tuple):
        rows = [r for r in value if isinstance(r, list | tuple)]
        if rows and len(rows) == len(value) and len({len(r) for r in rows}) > 1:
            lens = [len(r) for r in rows]
            k = next(i for i, n in enumerate(lens) if n != lens[0])
            raise ValueError(
                f"{what} rows have different lengths (row 0 has {lens[0]}, row {k} has {lens[k]}); "
                "every row holds one number per joint"
            )
        flat = [(i, j, x) for i, r in enumerate(rows) for j, x in enumerate(r)] if rows else []
        flat += [(i, None, x) for i, x in enumerate(value) if not isinstance(x, list | tuple)]
        for i, j, x in flat:
            if x is None or isinstance(x, bool) or not isinstance(x, int | float):
                at = f"[{i}]" if j is None else f"[{i}][{j}]"
                got = "null" if x is None else type(x).__name__
                raise ValueError(f"{what}{at} is {got}; send numbers")
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be numbers (a list of rows of numbers, or a numeric array)") from None
    if not np.isfinite(a).all():
        bad = np.argwhere(~np.isfinite(a))[0].tolist()
        raise ValueError(f"{what} contains NaN or inf (first at index {bad}); send finite numbers")
    return a


def _decode_actions(value: Any) -> np.ndarray:
    a = _to_grid(value, "actions")
    if a.ndim != 2:
        raise ValueError(f"actions must be a 2-D chunk [H, dof], got shape {list(a.shape)}")
    return a


def _decode_vector(value: Any) -> np.ndarray:
    a = _to_grid(value, "joints")
    if a.ndim != 1:
        raise ValueError(f"joints must be a vector [dof], got shape {list(a.shape)}")
    return a


_ARRAY = PlainSerializer(lambda a: np.asarray(a).tolist(), when_used="json")
Actions = Annotated[
    Any,
    BeforeValidator(_decode_actions),
    _ARRAY,
    WithJsonSchema(
        {
            "type": "array",
            "minItems": 1,
            "items": {"type": "array", "minItems": 1, "items": {"type": "number"}},
            "description": "a joint chunk [H, dof], H ≥ 1 rows of the model's dof numbers each (absolute joint "
            "targets; gripper last, 1 = open)",
        }
    ),
]
Joints = Annotated[
    Any,
    BeforeValidator(_decode_vector),
    _ARRAY,
    WithJsonSchema({"type": "array", "items": {"type": "number"}, "description": "joint positions [dof]"}),
]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", arbitrary_types_allowed=True)


class ErrorDetail(BaseModel):
    field: str | None = Field(None, description="where in the request the problem is, e.g. body.actions")
    reason: str = Field(description="what is wrong and how to fix it")


class ErrorBody(BaseModel):
    error: ErrorDetail


class RolloutRequest(_Strict):
    """Stateless: one conditioning observation and a joint chunk → the frames the world model predicts."""

    model: str | None = Field(None, description="model id from GET /v1/models; the server's default if absent")
    frames: dict[str, Image] = Field(description="the conditioning frame of every camera of the model, by name")
    joints: Joints | None = Field(
        None, description="the joint positions the chunk starts from; the twin's home pose if absent"
    )
    actions: Actions
    seed: int = Field(
        0, ge=0, le=2**63 - 1, description="noise seed: the same request with the same seed gives the same frames"
    )
    steps: int | None = Field(None, ge=1, le=100, description="sampler steps; the server default if absent")
    image_format: Literal["png", "jpeg"] = Field("png", description="encoding of the returned JSON images")


class RolloutResponse(BaseModel):
    model: str
    frames: dict[str, list[ImagePayload]] = Field(description="per camera one generated frame per action")
    ee_poses: list[list[list[list[float]]]] = Field(description="[H, arms, 4, 4] FK of the commanded joints")
    rounds: int = Field(description="world-model rounds of 15 frames this chunk took")
    timings: dict[str, float]


class SessionCreate(_Strict):
    """A closed-loop episode: start from a twin task's scene, or from an observation the client uploads — one of
    ``task`` and ``frames``, not both."""

    model_config = ConfigDict(
        extra="forbid",
        arbitrary_types_allowed=True,
        json_schema_extra={"oneOf": [{"required": ["task"]}, {"required": ["frames"]}]},
    )

    task: str | None = Field(None, description="a twin task (GET /v1/models lists them); the scene comes from seed")
    seed: int = Field(0, ge=0, le=2**31 - 1, description="scene seed (twin task) and noise seed")
    frames: dict[str, Image] | None = Field(None, description="an uploaded first observation instead of a task")
    joints: Joints | None = Field(None, description="joint positions of the uploaded observation")
    instruction: str | None = Field(None, max_length=1000, description="the language instruction (uploaded scenes)")
    policy: str = Field("client", max_length=200, description="the name the episode is recorded under")
    model: str | None = None
    steps: int | None = Field(None, ge=1, le=100)
    image_format: Literal["png", "jpeg"] = "png"


class SessionInfo(BaseModel):
    session: str
    model: str
    cameras: list[str]
    image_size: list[int]
    joint_names: list[str]
    action_dim: int
    instruction: str
    max_chunk: int
    frames: dict[str, list[ImagePayload]] = Field(description="the first observation (one frame per camera)")
    joints: list[float]
    expires_in_s: float


class StepRequest(_Strict):
    actions: Actions
    decode_last: int | None = Field(
        None, ge=1, description="return only the last N frames of the chunk (what the policy looks at)"
    )


class StepResponse(BaseModel):
    frames: dict[str, list[ImagePayload]]
    ee_poses: list[list[list[list[float]]]]
    steps: int = Field(description="executed actions in the episode so far")
    rounds: int
    timings: dict[str, float]


class CloseRequest(_Strict):
    label: str | None = Field(None, max_length=200, description="a free label stored with the episode")


class EpisodeInfo(BaseModel):
    id: str
    policy: str | None
    task: str | None
    seed: int | None
    model: str | None
    action_interface: str | None
    status: str
    steps: int | None
    rounds: int | None
    success: bool | None = None
    judge: dict | None = None
    label: str | None = None
    created: float
    finished: float | None = None
    mcap: str = Field(description="URL path of the episode's MCAP file")


class ModelInfo(BaseModel):
    id: str
    default: bool
    action_interface: str
    embodiment: str
    cameras: list[str]
    image_size: list[int]
    joint_names: list[str]
    round_frames: int
    tasks: list[str]
    precision: Literal["fp32", "bf16"] = Field(
        "fp32", description="how the server computes the DiT and the codec (bf16: CPU autocast, `serve --precision`)"
    )
    detail_carry: float = Field(
        0.0,
        description="decoded frames keep the first observation's detail where they still match its codec round trip, "
        "faded out by this difference × 255 (0: frames as decoded; `serve --detail-carry`)",
    )
    reproject_from: Literal["round", "first"] = Field(
        "round",
        description="what a reprojecting model's wrist warp samples each round: the round's conditioning latent "
        "(round) or the episode's first observation (first; `serve --reproject-from`)",
    )

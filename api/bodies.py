"""Request and reply bodies in either encoding: JSON, or msgpack-numpy (openpi's wire format, raw arrays).

A request body is parsed by its ``Content-Type`` and validated into its schema, with images checked from their
headers against the model's size and one pixel budget per request before any is decoded. A reply is msgpack if
the client asks for it (``Accept``) or spoke it (``Content-Type``, unless it accepts JSON), JSON otherwise.
"""

from __future__ import annotations

import functools
import json

import numpy as np
from fastapi import Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response
from pydantic import BaseModel, ValidationError
from starlette.concurrency import run_in_threadpool

from api import schemas as S
from api.errors import ApiError
from echoarena_client.msgpack_numpy import WireFormatError, packb, unpackb

__all__ = ["MSGPACK", "parse_body", "reply", "wants_msgpack"]

MSGPACK = "application/msgpack"


async def parse_body(request: Request, model: type[BaseModel], models: dict, default_model: str):
    """The body as ``model``: 415 for another encoding, 400 for bytes that do not decode, 422 naming a bad field.

    ``models`` (id → world model) and ``default_model`` give the image size a body's images must have."""
    ctype = request.headers.get("content-type", "application/json").split(";")[0].strip().lower()
    body = await request.body()
    try:
        if ctype in (MSGPACK, "application/x-msgpack"):
            obj = unpackb(body)
        elif ctype in ("application/json", ""):
            obj = json.loads(body or b"null")
        else:
            raise ApiError(415, f"Content-Type {ctype!r}: send application/json or {MSGPACK}", "headers.content-type")
    except ApiError:
        raise
    except WireFormatError as e:
        raise ApiError(400, f"body is not valid msgpack-numpy: {e.reason}", ".".join(("body", *e.path))) from None
    except Exception as e:
        raise ApiError(400, f"body is not valid {'msgpack' if 'msgpack' in ctype else 'JSON'}: {e}", "body") from None
    if not isinstance(obj, dict):
        raise ApiError(422, f"body must be an object with the fields of {model.__name__}", "body")
    # Images are checked from their headers against the model's size and one pixel budget per request, before
    # any is decoded (a small PNG can hold a huge picture).
    target = models.get(obj.get("model") or default_model) if isinstance(obj.get("model"), str | None) else None
    context = {
        "image_size": tuple(target.image_size) if target is not None else None,
        "pixel_budget": [S.MAX_REQUEST_PIXELS],
    }
    try:
        return await run_in_threadpool(functools.partial(model.model_validate, obj, context=context))
    except ValidationError as e:
        raise RequestValidationError([{**err, "loc": ("body", *err["loc"])} for err in e.errors()]) from None


def wants_msgpack(request: Request) -> bool:
    return MSGPACK in request.headers.get("accept", "") or (
        MSGPACK in request.headers.get("content-type", "") and "json" not in request.headers.get("accept", "")
    )


def reply(request: Request, payload: dict, frames: dict[str, np.ndarray] | None, fmt: str = "png") -> Response:
    """``frames``: camera → uint8 [T, H, W, 3]; arrays in msgpack, PNG/JPEG base64 lists in JSON."""
    if wants_msgpack(request):
        if frames is not None:
            payload["frames"] = {c: np.ascontiguousarray(v) for c, v in frames.items()}
        return Response(packb(payload), media_type=MSGPACK)
    if frames is not None:
        payload["frames"] = {c: [S.encode_image(f, fmt) for f in v] for c, v in frames.items()}
    return JSONResponse(payload)

"""Images on the wire: PNG/JPEG base64 in JSON bodies, uint8 arrays in msgpack — shared by the service and its clients.

Decoding trusts nothing: an image's size is read from its header and checked (against the size a model takes, a
per-image cap and a per-request pixel budget) before any pixel is decoded, since a small PNG can hold a huge picture.
"""

from __future__ import annotations

import base64
import binascii
import io
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, Field

__all__ = [
    "ImagePayload",
    "MAX_IMAGE_BYTES",
    "MAX_IMAGE_PIXELS",
    "MAX_REQUEST_PIXELS",
    "check_size",
    "decode_image",
    "encode_image",
]

MAX_IMAGE_BYTES = 8 * 2**20


class ImagePayload(BaseModel):
    """An encoded image in a JSON body."""

    format: Literal["png", "jpeg"] = Field("png", description="png (lossless, the default) or jpeg")
    data: str = Field(description="the encoded file, base64")


MAX_IMAGE_PIXELS = 2048 * 2048  # one decoded image, whatever the model
MAX_REQUEST_PIXELS = 16 * 2**20  # all images of one request together (≈ 48 MiB of RGB)


def check_size(h: int, w: int, ctx: dict) -> None:
    """Refuse an image of the wrong size or one over the pixel budgets — from its header, before decoding it."""
    want = ctx.get("image_size")
    if want is not None and (h, w) != tuple(want):
        raise ValueError(f"image is {h}×{w} (height×width); the model takes {want[0]}×{want[1]}: resize it first")
    if h * w > MAX_IMAGE_PIXELS:
        raise ValueError(f"image is {h}×{w}, more than {MAX_IMAGE_PIXELS} pixels; send the model's image size")
    budget = ctx.get("pixel_budget")  # a one-item list shared by every image of the request
    if budget is not None:
        budget[0] -= h * w
        if budget[0] < 0:
            raise ValueError(f"the request's images hold more than {MAX_REQUEST_PIXELS} pixels in all; send fewer")


def decode_image(value: Any, ctx: dict | None = None) -> np.ndarray:
    """One image from the wire — a JSON ``ImagePayload`` (or a bare base64 string) or a msgpack uint8 array — as
    uint8 [H, W, 3], its size checked from the header before it is decoded. ``ctx``: ``image_size`` (the size it
    must have) and ``pixel_budget`` (a one-item list every image of a request draws from), both optional."""
    ctx = ctx or {}
    if isinstance(value, np.ndarray):
        if value.dtype != np.uint8 or value.ndim != 3 or value.shape[2] != 3:
            raise ValueError(f"an image array must be uint8 [H, W, 3], got {value.dtype} {list(value.shape)}")
        check_size(value.shape[0], value.shape[1], ctx)
        return value
    if isinstance(value, str):
        value = {"data": value}
    if not isinstance(value, dict):
        raise ValueError('an image is {"format": "png"|"jpeg", "data": "<base64>"} (or a uint8 array in msgpack)')
    p = ImagePayload.model_validate(value)
    if len(p.data) > MAX_IMAGE_BYTES * 4 // 3 + 4:
        raise ValueError(f"image is over {MAX_IMAGE_BYTES} bytes; the limit is {MAX_IMAGE_BYTES}")
    try:
        raw = base64.b64decode(p.data, validate=True)
    except (binascii.Error, ValueError):
        raise ValueError("image data is not valid base64") from None
    if len(raw) > MAX_IMAGE_BYTES:
        raise ValueError(f"image is {len(raw)} bytes; the limit is {MAX_IMAGE_BYTES}")
    from PIL import Image as PILImage

    try:
        with PILImage.open(io.BytesIO(raw), formats=("PNG", "JPEG")) as im:  # reads the header only
            w, h = im.size
            check_size(h, w, ctx)
            arr = np.asarray(im.convert("RGB"))
    except ValueError:
        raise
    except Exception as e:  # PIL raises many types for a corrupt or unknown file
        raise ValueError(f"image could not be decoded as PNG or JPEG ({p.format}): {type(e).__name__}") from None
    return arr


def encode_image(img: np.ndarray, fmt: str = "png", quality: int = 90) -> dict:
    """uint8 [H, W, 3] → ``{"format", "data"}`` as a JSON body carries it."""
    from PIL import Image as PILImage

    buf = io.BytesIO()
    PILImage.fromarray(np.ascontiguousarray(img)).save(buf, format="PNG" if fmt == "png" else "JPEG", quality=quality)
    return {"format": fmt, "data": base64.b64encode(buf.getvalue()).decode()}

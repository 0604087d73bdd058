"""openpi's msgpack-numpy wire format, spoken directly (``openpi-client`` pins numpy<2, so we do not import it).

ndarray → ``{b"__ndarray__": True, b"data": bytes, b"dtype": dtype.str, b"shape": shape}``; numpy scalar →
``{b"__npgeneric__": True, b"data": item, b"dtype": dtype.str}``. Object, void and complex arrays are refused, as
openpi refuses them. Unpacked arrays are read-only views of the message buffer.
"""

from __future__ import annotations

import functools

import msgpack
import numpy as np

__all__ = ["packb", "unpackb"]


def _pack_array(obj):
    if isinstance(obj, np.ndarray | np.generic) and obj.dtype.kind in ("V", "O", "c"):
        raise ValueError(f"unsupported dtype {obj.dtype} for msgpack-numpy (object, void and complex are refused)")
    if isinstance(obj, np.ndarray):
        return {
            b"__ndarray__": True,
            b"data": np.ascontiguousarray(obj).tobytes(),
            b"dtype": obj.dtype.str,
            b"shape": obj.shape,
        }
    if isinstance(obj, np.generic):
        return {b"__npgeneric__": True, b"data": obj.item(), b"dtype": obj.dtype.str}
    return obj


def _unpack_array(obj):
    if b"__ndarray__" in obj:
        return np.ndarray(buffer=obj[b"data"], dtype=np.dtype(obj[b"dtype"]), shape=obj[b"shape"])
    if b"__npgeneric__" in obj:
        return np.dtype(obj[b"dtype"]).type(obj[b"data"])
    return obj


packb = functools.partial(msgpack.packb, default=_pack_array)
unpackb = functools.partial(msgpack.unpackb, object_hook=_unpack_array)

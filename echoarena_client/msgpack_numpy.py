"""openpi's msgpack-numpy wire format, spoken directly (``openpi-client`` pins numpy<2, so we do not import it).

ndarray → ``{b"__ndarray__": True, b"data": bytes, b"dtype": dtype.str, b"shape": shape}``; numpy scalar →
``{b"__npgeneric__": True, b"data": item, b"dtype": dtype.str}``. Unpacked arrays are read-only views of the message
buffer.

Decoding is the boundary where bytes from another process become arrays, so it trusts nothing: only plain bool,
integer and float dtypes are built (an object dtype would turn client bytes into object pointers and crash the
process; a string or void dtype builds garbage or raises deep inside numpy), the shape must be a short list of
non-negative integers, and the buffer must hold exactly ``prod(shape) × itemsize`` bytes. Anything else raises
:class:`WireFormatError` (a ``ValueError``) whose message names the problem and the fix.
"""

from __future__ import annotations

import functools
import math

import msgpack
import numpy as np

__all__ = ["packb", "unpackb", "WireFormatError", "ALLOWED_KINDS", "MAX_NDIM"]

ALLOWED_KINDS = ("b", "i", "u", "f")  # bool, signed and unsigned integers, floats
MAX_NDIM = 8
MAX_DEPTH = 32  # nesting of maps and lists in one message


class WireFormatError(ValueError):
    """A msgpack-numpy message that does not describe plain numeric arrays; ``path`` is the offending field's keys."""

    def __init__(self, reason: str, path: tuple[str, ...] = ()):
        self.reason, self.path = reason, tuple(path)
        super().__init__(f"{'.'.join(path)}: {reason}" if path else reason)


def _pack_array(obj):
    if isinstance(obj, np.ndarray | np.generic) and obj.dtype.kind not in ALLOWED_KINDS:
        raise ValueError(f"unsupported dtype {obj.dtype} for msgpack-numpy: only bool, integer and float arrays travel")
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


def _dtype(value) -> np.dtype:
    if isinstance(value, bytes):
        value = value.decode("ascii", "replace")
    if not isinstance(value, str) or len(value) > 8:
        raise WireFormatError(f"array dtype {value!r} is not a dtype string such as '<f4'")
    try:
        dt = np.dtype(value)
    except Exception:  # TypeError, ValueError, SyntaxError … for strings numpy cannot parse
        raise WireFormatError(f"array dtype {value!r} is not a numpy dtype; send e.g. '<f4', '<f8', '|u1'") from None
    if dt.kind not in ALLOWED_KINDS or dt.fields is not None or dt.subdtype is not None:
        raise WireFormatError(f"array dtype {value!r} is not allowed: send bool, integer or float arrays")
    return dt


def _shape(value) -> tuple[int, ...]:
    if not isinstance(value, list | tuple) or len(value) > MAX_NDIM:
        raise WireFormatError(f"array shape {value!r} must be a list of at most {MAX_NDIM} non-negative integers")
    if not all(isinstance(n, int) and not isinstance(n, bool) and n >= 0 for n in value):
        raise WireFormatError(f"array shape {list(value)!r} must hold non-negative integers")
    return tuple(value)


def _unpack_array(obj):
    if b"__ndarray__" in obj:
        dt, shape, data = _dtype(obj.get(b"dtype")), _shape(obj.get(b"shape")), obj.get(b"data")
        if not isinstance(data, bytes):
            raise WireFormatError("array data must be raw bytes (msgpack bin)")
        want = math.prod(shape) * dt.itemsize
        if len(data) != want:
            raise WireFormatError(f"array data is {len(data)} bytes; shape {list(shape)} of {dt.str} needs {want}")
        return np.frombuffer(data, dtype=dt).reshape(shape)
    if b"__npgeneric__" in obj:
        dt, data = _dtype(obj.get(b"dtype")), obj.get(b"data")
        if not isinstance(data, bool | int | float):
            raise WireFormatError(f"a numpy scalar of dtype {dt.str} needs a number, got {type(data).__name__}")
        try:
            return dt.type(data)
        except (OverflowError, ValueError) as e:
            raise WireFormatError(f"numpy scalar {data!r} does not fit dtype {dt.str}: {e}") from None
    return obj


packb = functools.partial(msgpack.packb, default=_pack_array)


def unpackb(packed: bytes, **kwargs):
    """Decode one message; every malformed input raises :class:`WireFormatError` naming where (``path``) and why."""
    try:
        obj = msgpack.unpackb(packed, **kwargs)
    except msgpack.StackError:
        raise WireFormatError(f"message is nested too deeply to decode; keep it under {MAX_DEPTH} levels") from None
    except msgpack.ExtraData:
        raise WireFormatError("body holds bytes after one complete msgpack message; send exactly one") from None
    except msgpack.FormatError:
        raise WireFormatError("body is not msgpack: it uses a byte that msgpack never writes") from None
    except (ValueError, TypeError, UnicodeDecodeError) as e:
        raise WireFormatError(f"not a valid msgpack message: {type(e).__name__}: {e}") from None
    return _decode(obj, (), 0)


def _decode(obj, path: tuple[str, ...], depth: int):
    """Turn array and scalar maps into numpy values, depth first; ``path`` names the field for error messages."""
    if depth > MAX_DEPTH:
        raise WireFormatError(f"message is nested more than {MAX_DEPTH} levels deep; send flat fields", path)
    if isinstance(obj, list):
        return [_decode(v, (*path, str(i)), depth + 1) for i, v in enumerate(obj)]
    if not isinstance(obj, dict):
        return obj
    if b"__ndarray__" in obj or b"__npgeneric__" in obj:
        try:
            return _unpack_array(obj)
        except WireFormatError as e:
            raise WireFormatError(str(e), path) from None
    return {
        k: _decode(v, (*path, k.decode(errors="replace") if isinstance(k, bytes) else str(k)), depth + 1)
        for k, v in obj.items()
    }

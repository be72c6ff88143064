"""The network server's message encoding: msgpack, with numpy arrays as raw bytes + dtype + shape.

An array travels as the map ``{"__ndarray__": true, "data": <bytes>, "dtype": "<f4", "shape":
[42]}`` (``dtype`` is numpy's ``dtype.str``: byte order, kind, item size), so any msgpack library
in any language can build one; numpy scalars travel as plain numbers.
"""

from __future__ import annotations

from typing import Any

import msgpack
import numpy as np

__all__ = ["WireError", "pack", "unpack"]

_ARRAY = "__ndarray__"


class WireError(ValueError):
    """A message that is not msgpack, or an array map whose bytes do not fit its dtype and shape."""


def _encode(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        arr = np.ascontiguousarray(obj)
        return {
            _ARRAY: True,
            "data": arr.tobytes(),
            "dtype": arr.dtype.str,
            "shape": list(arr.shape),
        }
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"cannot encode {type(obj).__name__} (send numpy arrays, numbers, strings)")


def _decode(obj: dict) -> Any:
    if obj.get(_ARRAY) is not True:
        return obj
    try:
        dtype = np.dtype(obj["dtype"])
        shape = tuple(int(s) for s in obj["shape"])
        return np.frombuffer(obj["data"], dtype=dtype).reshape(shape)
    except (KeyError, TypeError, ValueError) as err:
        raise WireError(
            f"bad array: expected {{'data': bytes, 'dtype': numpy dtype string, 'shape': [int]}} "
            f"whose bytes fill the shape ({err})"
        ) from err


def pack(message: Any) -> bytes:
    """A message (maps, lists, strings, numbers, numpy arrays) -> msgpack bytes."""
    return msgpack.packb(message, default=_encode, use_bin_type=True)


def unpack(data: bytes | str) -> Any:
    """msgpack bytes -> the message, arrays as read-only numpy arrays.

    Raises:
        WireError: not msgpack (a text frame, truncated data) or a malformed array.
    """
    if isinstance(data, str):
        raise WireError("expected a binary msgpack frame, got a text frame")
    try:
        return msgpack.unpackb(data, object_hook=_decode, raw=False)
    except WireError:
        raise
    except Exception as err:  # msgpack raises several unrelated types for bad input
        raise WireError(f"not a msgpack message: {type(err).__name__}: {err}") from err

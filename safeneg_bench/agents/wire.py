"""The wire format of what an agent's process sends to the harness: plain data only, no pickles.

A message is JSON for its structure (None, bool, int, float, str, lists and dicts with string
keys) and raw bytes for its arrays: ``[8-byte little-endian header length][JSON header][array
bytes ...]``. Each array stands in the JSON as ``{"__array__": i, "dtype": "<f4", "shape": [..]}``
and its bytes follow the header in order. Only boolean and numeric dtypes cross (no object,
structured or void dtypes), so decoding builds numbers and arrays and never runs code: what an
agent sends cannot change the harness, however the sender built it (``pickle`` runs whatever
``__reduce__`` says while it loads; this does not).

Tuples arrive as lists. NaN and infinities cross as JSON's ``NaN`` / ``Infinity``.
"""

from __future__ import annotations

import json
import math
import struct

import numpy as np

_HEADER = struct.Struct("<Q")
_ARRAY_KINDS = "biuf"  # bool, signed and unsigned integers, floats
_MAX_DEPTH = 32


class WireError(ValueError):
    """Bytes that are not a message of this format, or a value it does not carry (one line)."""


def encode(value) -> bytes:
    """A message holding ``value``; raises :class:`WireError` for anything but plain data."""
    buffers: list[bytes] = []

    def plain(item, depth: int):
        if depth > _MAX_DEPTH:
            raise WireError(f"nested deeper than {_MAX_DEPTH} levels")
        if item is None or isinstance(item, (bool, int, float, str)):
            return item
        if isinstance(item, np.generic):
            return plain(item.item(), depth)
        if isinstance(item, np.ndarray):
            if item.dtype.kind not in _ARRAY_KINDS or item.dtype.fields is not None:
                raise WireError(f"an array of dtype {item.dtype} cannot be sent (bool, int, uint or float)")
            array = np.ascontiguousarray(item)
            buffers.append(array.tobytes())
            return {"__array__": len(buffers) - 1, "dtype": array.dtype.str, "shape": list(array.shape)}
        if isinstance(item, (list, tuple)):
            return [plain(v, depth + 1) for v in item]
        if isinstance(item, dict):
            if not all(isinstance(k, str) for k in item):
                raise WireError("a dict with non-string keys cannot be sent")
            if "__array__" in item:
                raise WireError("a dict with the key '__array__' cannot be sent")
            return {k: plain(v, depth + 1) for k, v in item.items()}
        raise WireError(f"a {type(item).__name__} cannot be sent (plain data and numeric arrays only)")

    header = json.dumps(plain(value, 0), separators=(",", ":")).encode()
    return b"".join([_HEADER.pack(len(header)), header, *buffers])


def decode(message: bytes):
    """The value of a message; raises :class:`WireError` for bytes that are not one."""
    view = memoryview(message)
    if len(view) < _HEADER.size:
        raise WireError(f"a message of {len(view)} bytes is shorter than its header")
    (length,) = _HEADER.unpack_from(view)
    if length > len(view) - _HEADER.size:
        raise WireError(f"a header of {length} bytes does not fit a message of {len(view)}")
    try:
        structure = json.loads(bytes(view[_HEADER.size : _HEADER.size + length]))
    except (ValueError, RecursionError) as error:
        raise WireError(f"the header is not JSON ({type(error).__name__})") from None
    offset = _HEADER.size + length
    arrays: list[np.ndarray] = []

    def build(item, depth: int):
        nonlocal offset
        if depth > _MAX_DEPTH:
            raise WireError(f"nested deeper than {_MAX_DEPTH} levels")
        if isinstance(item, list):
            return [build(v, depth + 1) for v in item]
        if isinstance(item, dict) and "__array__" in item:
            if item["__array__"] != len(arrays) or set(item) != {"__array__", "dtype", "shape"}:
                raise WireError("an array entry out of order or with other fields")
            try:
                dtype = np.dtype(str(item["dtype"]))
            except TypeError:
                raise WireError(f"unknown dtype {item['dtype']!r}") from None
            if dtype.kind not in _ARRAY_KINDS or dtype.fields is not None:
                raise WireError(f"an array of dtype {dtype} is not allowed")
            shape = item["shape"]
            if not isinstance(shape, list) or not all(isinstance(n, int) and n >= 0 for n in shape):
                raise WireError(f"an array shape {shape!r}, expected a list of non-negative integers")
            size = dtype.itemsize * math.prod(shape)  # Python integers: no overflow
            if offset + size > len(view):
                raise WireError("an array's bytes run past the end of the message")
            array = np.frombuffer(view[offset : offset + size], dtype=dtype).reshape(shape).copy()
            offset += size
            arrays.append(array)
            return array
        if isinstance(item, dict):
            return {k: build(v, depth + 1) for k, v in item.items()}
        return item

    value = build(structure, 0)
    if offset != len(view):
        raise WireError(f"{len(view) - offset} bytes left over after the message")
    return value

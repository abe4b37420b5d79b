"""The wire codec of duav messages: msgpack with numpy arrays as raw bytes.

Layout of one encoded message (the whole payload is valid msgpack, so any
msgpack tool can read a recording)::

    fixarray(2) [ header: map, blob: bin32 ]

``header`` holds ``_t`` (message type name), ``_v`` (schema version),
``_pub_ns`` (publish time, set by :func:`encode`) and every field; a numpy array
field is replaced by ``{"__nd__": [dtype, shape, offset]}`` pointing into
``blob``, the concatenated raw array bytes.  :func:`decode` rebuilds arrays with
``np.frombuffer`` over the payload itself: an image decodes **without a copy**
(the arrays are read-only views of the payload).

Errors: every way a payload can be wrong raises :class:`DecodeError` (a
``ValueError``), which the node runtime counts and drops.
"""

from __future__ import annotations

import math
import struct
import time
from typing import Any, TypeVar

import msgpack
import numpy as np
import pydantic

_BIN32 = struct.Struct(">BI")
_REGISTRY: dict[str, type] = {}
M = TypeVar("M")


class DecodeError(ValueError):
    """A payload that is not a valid duav message of the expected type and version."""


def register(cls: type) -> type:
    """Class decorator: make a message model decodable by its type name."""
    _REGISTRY[cls.__name__] = cls
    return cls


def registry() -> dict[str, type]:
    return dict(_REGISTRY)


def _flatten(value: Any, arrays: list[np.ndarray], offset: list[int]) -> Any:
    if isinstance(value, np.ndarray):
        a = np.ascontiguousarray(value)
        ref = {"__nd__": [a.dtype.str, list(a.shape), offset[0]]}
        arrays.append(a)
        offset[0] += a.nbytes
        return ref
    if isinstance(value, dict):
        return {k: _flatten(v, arrays, offset) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_flatten(v, arrays, offset) for v in value]
    if isinstance(value, pydantic.BaseModel):
        return {k: _flatten(getattr(value, k), arrays, offset) for k in type(value).model_fields}
    return value


def encode(msg: pydantic.BaseModel, pub_ns: int | None = None) -> bytes:
    """Encode a registered message model into one payload (see module doc)."""
    arrays: list[np.ndarray] = []
    offset = [0]
    header = {k: _flatten(getattr(msg, k), arrays, offset) for k in type(msg).model_fields}
    header["_t"] = type(msg).__name__
    header["_v"] = getattr(msg, "SCHEMA_VERSION", 1)
    header["_pub_ns"] = time.time_ns() if pub_ns is None else pub_ns
    head = msgpack.packb(header, use_bin_type=True)
    parts = [b"\x92", head, _BIN32.pack(0xC6, offset[0])]
    parts.extend(a.data for a in arrays)  # type: ignore[misc]
    return b"".join(parts)


def _rebuild(value: Any, buf: memoryview, base: int) -> Any:
    if isinstance(value, dict):
        nd = value.get("__nd__")
        if nd is not None and len(value) == 1:
            try:
                dtype, shape, off = np.dtype(nd[0]), tuple(int(s) for s in nd[1]), int(nd[2])
                count = math.prod(shape)
                return np.frombuffer(buf, dtype=dtype, count=count, offset=base + off).reshape(
                    shape)
            except (TypeError, ValueError, IndexError) as exc:
                raise DecodeError(f"bad array reference {nd!r}: {exc}") from exc
        return {k: _rebuild(v, buf, base) for k, v in value.items()}
    if isinstance(value, list):
        return [_rebuild(v, buf, base) for v in value]
    return value


def decode_header(payload: bytes | bytearray | memoryview) -> tuple[dict[str, Any], int]:
    """Parse the msgpack header; returns ``(header, blob_offset)`` without building arrays."""
    buf = memoryview(payload)
    if len(buf) < 7 or buf[0] != 0x92:
        raise DecodeError(f"not a duav message ({len(buf)} bytes, first byte "
                          f"{buf[0] if len(buf) else None!r})")
    # Feed the header in chunks: feeding the whole payload would copy a whole image.
    unpacker = msgpack.Unpacker(raw=False, max_buffer_size=len(buf), strict_map_key=False)
    fed, chunk = 1, 2048
    while True:
        unpacker.feed(buf[fed:fed + chunk])
        fed += chunk
        try:
            header = unpacker.unpack()
            break
        except msgpack.OutOfData:
            if fed >= len(buf):
                raise DecodeError("truncated msgpack header") from None
            chunk *= 4
        except (msgpack.exceptions.UnpackException, ValueError, TypeError) as exc:
            raise DecodeError(f"bad msgpack header: {exc}") from exc
    if not isinstance(header, dict) or "_t" not in header:
        raise DecodeError("header is not a map with a type name")
    pos = 1 + unpacker.tell()
    if len(buf) < pos + 5 or buf[pos] != 0xC6:
        raise DecodeError("missing array blob")
    (_, blob_len) = _BIN32.unpack_from(buf, pos)
    base = pos + 5
    if base + blob_len != len(buf):
        raise DecodeError(f"blob length {blob_len} does not match payload ({len(buf) - base})")
    return header, base


def decode(payload: bytes | bytearray | memoryview, expected: type[M] | None = None) -> M:
    """Decode one payload into its message model (see :func:`decode_with_pub_ns`)."""
    return decode_with_pub_ns(payload, expected)[0]


def decode_with_pub_ns(payload: bytes | bytearray | memoryview,
                       expected: type[M] | None = None) -> tuple[M, int | None]:
    """Decode one payload into ``(message, publish time in ns or None)``.

    Parameters
    ----------
    payload
        The bytes of one message.
    expected
        If given, the payload must be of this model type and its schema version.

    Raises
    ------
    DecodeError
        Garbage, truncation, an unknown type, a wrong version or a field that fails
        the model's validation.
    """
    header, base = decode_header(payload)
    tname, version = header.pop("_t"), header.pop("_v", None)
    pub_ns = header.pop("_pub_ns", None)
    cls = _REGISTRY.get(tname) if expected is None else expected
    if cls is None:
        raise DecodeError(f"unknown message type {tname!r}")
    if tname != cls.__name__:
        raise DecodeError(f"expected {cls.__name__}, got {tname!r}")
    want = getattr(cls, "SCHEMA_VERSION", 1)
    if version != want:
        raise DecodeError(f"{tname} schema version {version!r}, this build reads {want}")
    fields = _rebuild(header, memoryview(payload), base)
    try:
        msg = cls.model_validate(fields)  # type: ignore[attr-defined]
    except pydantic.ValidationError as exc:
        raise DecodeError(f"{tname} failed validation: {exc.errors()[:3]}") from exc
    return msg, pub_ns if isinstance(pub_ns, int) else None

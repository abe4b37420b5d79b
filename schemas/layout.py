"""Fixed wire layouts: the trusted fast path of :mod:`schemas.codec`, one cached per type.

Most message types carry only fixed-shape arrays (a pose, a covariance, a 3-vector): every
payload of such a type has the same array entries ``[dtype, shape, offset]`` in its header,
the same ``_t``/``_v``/``_nd`` tail and the same blob length.  A :class:`Layout` computes
these once per type, so that

* :meth:`Layout.encode` writes the constant parts from the cache and packs the header in
  one ``msgspec`` call -- the bytes are exactly those of the generic encoder
  (``tests/unit/test_codec_layout.py`` compares them for every type);
* :meth:`Layout.decode` (traffic between our own nodes, :func:`schemas.codec.decode_trusted`)
  checks the envelope and the blob length, then decodes the header with a ``msgspec`` decoder
  compiled once for the type, which checks in C what the model would: the exact field set,
  each field's type, bounds, literal values and container elements, every array entry
  ``[dtype, shape, offset]`` against the layout, ``_t``, ``_v`` and ``_nd``.  The arrays are
  then views of the payload at the layout's offsets, and the instance is built without
  pydantic.

Any payload the layout's decoder refuses (an integral float where an int is declared, which
the model converts; a corrupt byte) returns ``None``: the caller then takes the validated
path, which converts or refuses it (``DecodeError``, counted and dropped), so the trusted
path accepts exactly what the model accepts (``tests/unit/test_codec_layout.py``).
Types with their own validators (``Image``), optional or variable-shape arrays
(``MarkerDetection``) have no layout and always take the validated path.
"""

from __future__ import annotations

import math
import struct
import types
import typing
from typing import Any

import annotated_types
import msgspec
import numpy as np
import pydantic
from pydantic.functional_validators import BeforeValidator

from schemas.compiled import compiled, construct_checked

PREFIX = struct.Struct(">BBIBQ")  # fixarray(4), uint32 header length, uint64 publish time
HEAD0 = PREFIX.size
BIN32 = struct.Struct(">BI")
SMALL_ARRAY = 4096  # bytes: smaller arrays are copied (cheaper than a memoryview)
_ENCODER = msgspec.msgpack.Encoder()
_DECODER = msgspec.msgpack.Decoder()
_BOUNDS = {"ge": annotated_types.Ge, "gt": annotated_types.Gt, "le": annotated_types.Le,
           "lt": annotated_types.Lt}
_ASDICT = msgspec.structs.asdict
_PACK = PREFIX.pack
_UNPACK = PREFIX.unpack_from
_NDARRAY = np.ndarray


def _array_spec(meta: list[Any]) -> tuple[np.dtype, tuple[int | None, ...]] | None:
    for m in meta:
        if isinstance(m, BeforeValidator):
            return getattr(m.func, "duav_array", None)
    return None


def _is_array_field(ann: Any, meta: list[Any]) -> bool:
    """Any numpy field, also inside ``Optional`` (which a fixed layout cannot hold)."""
    if _array_spec(meta) is not None or ann is np.ndarray:
        return True
    if typing.get_origin(ann) is typing.Annotated:
        args = typing.get_args(ann)
        return _is_array_field(args[0], [*meta, *ann.__metadata__])
    if typing.get_origin(ann) in (typing.Union, types.UnionType):
        return any(_is_array_field(a, []) for a in typing.get_args(ann))
    return False


def _plain_type(ann: Any, meta: list[Any]) -> type | None:
    """The exact Python type msgpack gives for a field with no checks beyond its type."""
    if meta:
        return None
    if ann in (int, float, bool, str):
        return ann
    origin = typing.get_origin(ann)
    if origin is dict or ann is dict:
        return dict
    if origin is list or ann is list:
        return list
    return None


def _ms_type(ann: Any, meta: list[Any]) -> Any:
    """The msgspec type that accepts what the model's annotation accepts exactly (bounds,
    literals, optionals, containers with their elements); None if there is none."""
    origin, args = typing.get_origin(ann), typing.get_args(ann)
    if origin is typing.Annotated:
        return _ms_type(args[0], [*meta, *ann.__metadata__])
    if ann in (int, float):
        bounds: dict[str, Any] = {}
        for m in meta:
            kind = next((k for k, t in _BOUNDS.items() if isinstance(m, t)), None)
            if kind is None:
                return None
            bounds[kind] = getattr(m, kind)
        return typing.Annotated[ann, msgspec.Meta(**bounds)] if bounds else ann
    if meta:
        return None
    if ann in (bool, str) or ann is Any:
        return ann
    if origin is typing.Literal:
        return ann if all(type(a) in (str, int) for a in args) else None
    if origin in (typing.Union, types.UnionType):
        if len(args) == 2 and type(None) in args:
            inner = _ms_type(next(a for a in args if a is not type(None)), [])
            return None if inner is None else typing.Optional[inner]  # noqa: UP045
        return None
    if origin is dict and len(args) == 2 and args[0] is str:
        val = _ms_type(args[1], [])
        return None if val is None else dict[str, val]  # type: ignore[valid-type]
    if origin is list and len(args) == 1:
        item = _ms_type(args[0], [])
        return None if item is None else list[item]  # type: ignore[valid-type]
    if origin is tuple and args and Ellipsis not in args:
        items = [_ms_type(a, []) for a in args]
        return None if None in items else tuple.__class_getitem__(tuple(items))
    return None


def _literal_tuple(values: list[Any]) -> Any:
    """A fixed-length tuple type whose items are these exact values."""
    if not values:
        return tuple[()]
    return tuple.__class_getitem__(tuple(typing.Literal[v] for v in values))


class Layout:
    """The cached wire layout of one message type (see the module docstring).

    ``fixed`` is False for a type the fast path does not take (then :meth:`encode` and
    :meth:`decode` always return None).
    """

    __slots__ = ("cls", "name", "version", "names", "fixed", "arrays", "nd", "tail",
                 "blob_len", "blob_head", "decoder", "record", "fields_set")

    def __init__(self, cls: type[pydantic.BaseModel]) -> None:
        self.cls = cls
        self.name = cls.__name__
        self.version = getattr(cls, "SCHEMA_VERSION", 1)
        self.names = tuple(cls.model_fields)
        self.fixed = compiled(cls).usable and len(self.names) >= 2
        arrays: list[tuple[str, np.dtype, tuple[int, ...], list[Any], int]] = []
        fields: list[tuple[Any, ...]] = []
        off = 0
        for k, f in cls.model_fields.items():
            meta = list(f.metadata)
            spec = _array_spec(meta)
            if spec is not None:
                dt, shape = spec
                nb = dt.itemsize * math.prod(s or 0 for s in shape)
                if any(s is None for s in shape) or nb > SMALL_ARRAY or dt.str[0] not in "<|":
                    self.fixed = False
                    continue
                fixed_shape = tuple(int(s) for s in shape)  # type: ignore[arg-type]
                arrays.append((k, dt, fixed_shape, [dt.str, list(fixed_shape), off], off))
                # the header entry, checked exactly: [dtype, shape, offset]
                fields.append((k, tuple[typing.Literal[dt.str], _literal_tuple(list(fixed_shape)),
                                        typing.Literal[off]]))
                off += nb
            elif _is_array_field(f.annotation, meta):
                self.fixed = False  # an optional array: its entries vary per message
            else:
                t = _ms_type(f.annotation, meta)
                if t is None:
                    self.fixed = False
                else:
                    fields.append((k, t))
        self.arrays = tuple(arrays)
        self.nd = [a[0] for a in arrays]
        self.tail = {"_t": self.name, "_v": self.version, "_nd": self.nd}
        self.blob_len = off
        self.blob_head = BIN32.pack(0xC6, off)
        self.fields_set = frozenset(self.names)
        self.decoder = None
        if self.fixed:
            tail = [("duav_t", typing.Literal[self.name], msgspec.field(name="_t")),
                    ("duav_v", typing.Literal[self.version], msgspec.field(name="_v")),
                    ("duav_nd", _literal_tuple(self.nd), msgspec.field(name="_nd"))]
            struct = msgspec.defstruct(f"{self.name}Wire", [*fields, *tail],
                                       forbid_unknown_fields=True, gc=False)
            self.decoder = msgspec.msgpack.Decoder(struct)
        # one structured dtype over the blob: its fields are the arrays at their offsets
        self.record = np.dtype([(k, dt, shape) for k, dt, shape, _m, _o in arrays]) \
            if arrays else None

    def encode(self, msg: pydantic.BaseModel, stamp: int) -> bytes | None:
        """The payload of ``msg`` (publish time ``stamp``), or None: use the generic encoder."""
        if self.decoder is None:
            return None
        header = msg.__dict__
        if tuple(header) != self.names:  # another field order (or set): the generic encoder
            return None
        header = header.copy()
        chunks: list[bytes] = []
        for k, dt, shape, meta, _off in self.arrays:
            v = header[k]
            if type(v) is not np.ndarray or v.shape != shape or (v.dtype is not dt
                                                                 and v.dtype != dt):
                return None
            header[k] = meta
            chunks.append(v.tobytes())  # C order whatever the strides (small arrays)
        header.update(self.tail)
        try:
            head = _ENCODER.encode(header)
        except (TypeError, OverflowError, msgspec.EncodeError):
            return None  # e.g. a numpy scalar: the generic encoder converts it
        return b"".join([_PACK(0x94, 0xCE, len(head), 0xCF, stamp), head,
                         self.blob_head, *chunks])

    def decode(self, payload: bytes | bytearray | memoryview
               ) -> tuple[pydantic.BaseModel, int] | None:
        """``(message, publish time)`` of a payload that matches the layout, else None."""
        decoder = self.decoder
        if decoder is None:
            return None
        n = len(payload)
        if n < HEAD0 + 5:
            return None
        a, b, hlen, c, pub_ns = _UNPACK(payload, 0)
        pos = HEAD0 + hlen
        if a != 0x94 or b != 0xCE or c != 0xCF or pos + 5 + self.blob_len != n \
                or payload[pos:pos + 5] != self.blob_head:
            return None
        try:  # every field's type, bounds and elements, the array entries, _t, _v, _nd
            wire = decoder.decode(memoryview(payload)[HEAD0:pos])
        except (msgspec.DecodeError, TypeError, RecursionError):
            return None
        h = _ASDICT(wire)  # the fields in the model's order, then the three checked above
        del h["duav_t"], h["duav_v"], h["duav_nd"]
        if self.record is not None:  # every array: a view of the payload (read-only: bytes)
            buf = payload if type(payload) is bytes else bytes(payload)
            rec = _NDARRAY((), self.record, buf, pos + 5)
            for k in self.nd:
                h[k] = rec[k]
        return construct_checked(self.cls, h, self.fields_set), pub_ns


_LAYOUTS: dict[type, Layout] = {}


def layout(cls: type[pydantic.BaseModel]) -> Layout:
    """The cached layout of ``cls`` (built at first use)."""
    lay = _LAYOUTS.get(cls)
    if lay is None:
        lay = _LAYOUTS[cls] = Layout(cls)
    return lay


def pack_header(header: dict[str, Any]) -> bytes:
    """msgpack bytes of a header map: msgspec (fast), msgpack-python for what it refuses."""
    try:
        return _ENCODER.encode(header)
    except (TypeError, OverflowError, msgspec.EncodeError):
        import msgpack

        return msgpack.packb(header, use_bin_type=True)


def unpack_header(buf: memoryview) -> Any:
    """The object in ``buf`` (msgpack); raises ``ValueError`` for anything malformed."""
    try:
        return _DECODER.decode(buf)
    except (msgspec.DecodeError, TypeError, RecursionError) as exc:
        raise ValueError(str(exc)) from None

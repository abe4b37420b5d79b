"""The compiled header checks (schemas.compiled) accept exactly what the models accept and
build the same values; pydantic still handles (converts or rejects) everything else."""

from __future__ import annotations

import types
import typing
from typing import Any

import msgpack
import numpy as np
import pydantic
import pytest
from pydantic.functional_validators import BeforeValidator

from schemas import DecodeError, Estimate, MarkerDetection, decode, encode, registry
from schemas.codec import _BIN32, _HEAD0, _PREFIX
from schemas.compiled import Slow, compiled


def _value(ann: Any, meta: list[Any], rng: np.random.Generator) -> Any:
    """A random valid value for one annotated field."""
    for m in meta:
        if isinstance(m, BeforeValidator):
            dt, shape = m.func.duav_array
            shp = tuple(int(rng.integers(0, 5)) if s is None else s for s in shape)
            if dt == np.uint8:
                return rng.integers(0, 256, shp, dtype=np.uint8)
            return rng.normal(size=shp).astype(dt)
    origin, args = typing.get_origin(ann), typing.get_args(ann)
    if origin is typing.Annotated:
        return _value(args[0], [*meta, *ann.__metadata__], rng)
    if ann is bool:
        return bool(rng.integers(0, 2))
    if ann is int:
        return int(rng.integers(0, 2**40))
    if ann is float:
        return float(rng.normal())
    if ann is str:
        return "".join(rng.choice(list("abcXYZ_ 9"), size=int(rng.integers(0, 6))))
    if ann is Any:
        return {"x": [1, 2.5, "s"]}
    if origin is typing.Literal:
        return args[int(rng.integers(0, len(args)))]
    if origin in (typing.Union, types.UnionType):
        inner = next(a for a in args if a is not type(None))
        return None if rng.random() < 0.3 else _value(inner, [], rng)
    if origin is dict:
        return {f"k{i}": _value(args[1], [], rng) for i in range(int(rng.integers(0, 4)))}
    if origin is list:
        return [_value(args[0], [], rng) for _ in range(int(rng.integers(0, 4)))]
    if origin is tuple:
        return tuple(_value(a, [], rng) for a in args)
    raise AssertionError(f"no generator for {ann!r}")


def _random(cls: type[pydantic.BaseModel], rng: np.random.Generator) -> pydantic.BaseModel:
    return cls.model_validate({k: _value(f.annotation, list(f.metadata), rng)
                               for k, f in cls.model_fields.items()})


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, np.ndarray):
        return (isinstance(b, np.ndarray) and a.dtype == b.dtype and a.shape == b.shape
                and np.array_equal(a, b, equal_nan=True))
    if isinstance(a, float) and isinstance(b, float):
        return a == b or (a != a and b != b)
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, list | tuple):
        return type(a) is type(b) and len(a) == len(b) and all(map(_same, a, b))
    return type(a) is type(b) and a == b


# Types with their own validators (Image: pixels or a compressed file, checked against its
# encoding) always go through the model.
MODEL_ONLY = {"Image"}
MESSAGES = sorted((k, v) for k, v in registry().items() if k not in MODEL_ONLY)


def test_only_types_with_own_validators_skip_the_fast_path() -> None:
    assert {k for k, v in registry().items() if not compiled(v).usable} == MODEL_ONLY


@pytest.mark.parametrize(("name", "cls"), MESSAGES)
def test_every_message_type_takes_the_fast_path_with_the_same_values(name: str, cls: type
                                                                     ) -> None:
    c = compiled(cls)
    assert c.usable, name
    rng = np.random.default_rng(abs(hash(name)) % 2**32)
    for _ in range(40):
        m = _random(cls, rng)
        payload = encode(m)
        hdr = _header_fields(payload)
        fast = c.build(dict(hdr))  # no Slow: the compiled checks accept every valid message
        slow = cls.model_validate(dict(hdr))
        assert fast.model_fields_set == slow.model_fields_set
        for k in cls.model_fields:
            assert _same(getattr(fast, k), getattr(slow, k)), (name, k)
        back = decode(payload, cls)
        for k in cls.model_fields:
            assert _same(getattr(back, k), getattr(m, k)), (name, k)


def _header_fields(payload: bytes) -> dict[str, Any]:
    """The field dict the codec hands to validation (arrays as read-only views)."""
    import math

    _, _, hlen, _, _ = _PREFIX.unpack_from(payload, 0)
    h = msgpack.unpackb(payload[_HEAD0:_HEAD0 + hlen], raw=False, strict_map_key=False)
    base = _HEAD0 + hlen + _BIN32.size
    for k in h.pop("_nd"):
        dt, shape, off = h[k]
        h[k] = np.frombuffer(payload, dtype=np.dtype(dt), count=math.prod(shape),
                             offset=base + off).reshape(tuple(shape))
    for k in ("_t", "_v"):
        h.pop(k)
    return h


def _reencode(payload: bytes, **changes: Any) -> bytes:
    """The payload with header fields changed (arrays: [dtype, shape, offset] entries)."""
    _, _, hlen, _, pub = _PREFIX.unpack_from(payload, 0)
    h = msgpack.unpackb(payload[_HEAD0:_HEAD0 + hlen], raw=False, strict_map_key=False)
    for k, v in changes.items():
        if v is KeyError:
            h.pop(k)
        else:
            h[k] = v
    head = msgpack.packb(h, use_bin_type=True)
    return (_PREFIX.pack(0x94, 0xCE, len(head), 0xCF, pub) + head
            + payload[_HEAD0 + hlen:])


def _est() -> Estimate:
    return Estimate(stamp_ns=5, estimator="gtsam", g_T_m=np.eye(4), v_g=np.zeros(3),
                    cov=np.eye(6), reliable=True, vision_age_s=0.25)


@pytest.mark.parametrize("change", [
    {"stamp_ns": -1},                      # Ge(0)
    {"reliable": "maybe"},                 # not a bool
    {"estimator": 3},                      # int for str
    {"trace": {"a": "x"}},                 # dict[str, int] value
    {"bogus": 1},                          # extra field
    {"g_T_m": ["<f8", [3, 3], 0]},         # wrong shape
    {"cov": KeyError},                     # missing required field
])
def test_what_the_model_refuses_is_refused(change: dict[str, Any]) -> None:
    payload = _reencode(encode(_est()), **change)
    with pytest.raises(DecodeError):
        decode(payload, Estimate)


@pytest.mark.parametrize("change", [
    {"vision_age_s": 1},                   # int for float
    {"success_rate": True},                # lax bool -> float
    {"seq": 2.0},                          # integral float -> int
    {"stamp_ns": "5"},                     # numeric str -> int
    {"reliable": "yes"},                   # lax str -> bool
])
def test_what_the_model_converts_is_converted_by_the_model(change: dict[str, Any]) -> None:
    payload = _reencode(encode(_est()), **change)
    hdr = _header_fields(payload)
    with pytest.raises(Slow):
        compiled(Estimate).build(dict(hdr))
    m, want = decode(payload, Estimate), Estimate.model_validate(hdr)
    for k in Estimate.model_fields:
        assert _same(getattr(m, k), getattr(want, k)), k


def test_a_float32_array_is_converted_as_before() -> None:
    m = MarkerDetection(stamp_ns=1, ok=True, c_T_m=np.eye(4), cov=np.eye(6))
    payload = encode(m)
    # Declare the pose as 16 float32 values (64 bytes = 16 * 4): the model converts to float64.
    p2 = _reencode(payload, c_T_m=["<f4", [4, 4], 0])
    back = decode(p2, MarkerDetection)
    assert back.c_T_m.dtype == np.float64 and back.c_T_m.shape == (4, 4)

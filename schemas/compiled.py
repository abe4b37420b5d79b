"""A compiled validator for decoded message headers: the same checks as the models, without
pydantic's per-message cost.

:func:`schemas.codec.decode` builds a field dict from the payload and must validate it.
``Model.model_validate`` costs tens of microseconds per message (a round trip decodes twice),
which the trusted traffic between our own nodes should not pay.  For each registered model
this module compiles, once, a checker per field from its annotation — ``int``/``float``/
``bool``/``str``, ``Literal``, ``X | None``, ``dict[str, V]``, ``list[str]``, fixed
``tuple[int, ...]``, ``Ge``/``Gt``/``Le``/``Lt`` bounds and the messages' numpy array fields
(exact dtype and shape) — and builds the instance without pydantic.  Anything it does not
accept *exactly* (a missing or extra field, an int where a float is declared, an array of
another dtype, a type it does not know) goes to ``model_validate``, which then converts or
rejects with its usual error: the fast path never accepts what the model would refuse, and
builds the same values (``tests/unit/test_schemas_compiled.py`` checks both on seeded
messages of every type).
"""

from __future__ import annotations

import types
import typing
from collections.abc import Callable
from typing import Any

import annotated_types
import numpy as np
import pydantic
from pydantic.functional_validators import BeforeValidator

M = typing.TypeVar("M", bound=pydantic.BaseModel)


class Slow(Exception):  # noqa: N818 - a control-flow signal, not an error
    """The fast path does not take this value: let pydantic validate the message."""


Check = Callable[[Any], Any]


def _slow(_v: Any) -> Any:
    raise Slow


def _exact(t: type) -> Check:
    def check(v: Any) -> Any:
        if type(v) is not t:
            raise Slow
        return v
    return check


def _bounded(inner: Check, meta: list[Any]) -> Check:
    bounds = []
    for m in meta:
        if isinstance(m, annotated_types.Ge):
            bounds.append(lambda v, b=m.ge: v >= b)
        elif isinstance(m, annotated_types.Gt):
            bounds.append(lambda v, b=m.gt: v > b)
        elif isinstance(m, annotated_types.Le):
            bounds.append(lambda v, b=m.le: v <= b)
        elif isinstance(m, annotated_types.Lt):
            bounds.append(lambda v, b=m.lt: v < b)
        else:
            return _slow
    if not bounds:
        return inner

    def check(v: Any) -> Any:
        v = inner(v)
        for ok in bounds:
            if not ok(v):
                raise Slow
        return v
    return check


def _array_check(spec: tuple[np.dtype, tuple[int | None, ...]]) -> Check:
    dt, shape = spec
    nd = len(shape)
    fixed = [(i, s) for i, s in enumerate(shape) if s is not None]

    def check(v: Any) -> Any:
        if type(v) is not np.ndarray or v.dtype != dt or v.ndim != nd:
            raise Slow
        vs = v.shape
        for i, s in fixed:
            if vs[i] != s:
                raise Slow
        return v
    return check


def _compile(ann: Any, meta: list[Any]) -> Check:
    for m in meta:  # a numpy array field of schemas.messages._array
        if isinstance(m, BeforeValidator):
            spec = getattr(m.func, "duav_array", None)
            return _array_check(spec) if spec is not None else _slow
    origin = typing.get_origin(ann)
    args = typing.get_args(ann)
    if origin is typing.Annotated:
        return _compile(args[0], [*meta, *ann.__metadata__])
    if ann in (int, float, bool, str):
        return _bounded(_exact(ann), meta)
    if meta:
        return _slow
    if ann is Any:
        return lambda v: v
    if origin is typing.Literal:
        allowed = set(args)
        types_ = {type(a) for a in args}

        def lit(v: Any) -> Any:
            if type(v) not in types_ or v not in allowed:
                raise Slow
            return v
        return lit
    if origin in (typing.Union, types.UnionType):
        if len(args) == 2 and type(None) in args:
            inner = _compile(next(a for a in args if a is not type(None)), [])

            def opt(v: Any) -> Any:
                return None if v is None else inner(v)
            return opt
        return _slow
    if origin is dict and len(args) == 2 and args[0] is str:
        val = _compile(args[1], [])
        if args[1] is Any:
            def dict_any(v: Any) -> Any:
                if type(v) is not dict or any(type(k) is not str for k in v):
                    raise Slow
                return v
            return dict_any

        def dict_of(v: Any) -> Any:
            if type(v) is not dict:
                raise Slow
            for k, x in v.items():
                if type(k) is not str:
                    raise Slow
                val(x)
            return v
        return dict_of
    if origin is list and len(args) == 1:
        item = _compile(args[0], [])

        def list_of(v: Any) -> Any:
            if type(v) is not list:
                raise Slow
            for x in v:
                item(x)
            return v
        return list_of
    if origin is tuple and args and Ellipsis not in args:
        items = [_compile(a, []) for a in args]
        n = len(items)

        def tup(v: Any) -> Any:  # msgpack gives a list; the model holds a tuple
            if type(v) not in (list, tuple) or len(v) != n:
                raise Slow
            return tuple(c(x) for c, x in zip(items, v, strict=True))
        return tup
    return _slow


class Compiled:
    """The compiled checks of one model class."""

    __slots__ = ("cls", "names", "checks", "usable")

    def __init__(self, cls: type[pydantic.BaseModel]) -> None:
        self.cls = cls
        self.checks = {k: _compile(f.annotation, list(f.metadata))
                       for k, f in cls.model_fields.items()}
        self.names = frozenset(self.checks)
        cfg = cls.model_config
        # Validators or a config the fast path does not reproduce: always pydantic.
        decorators = cls.__pydantic_decorators__
        self.usable = (not (decorators.field_validators or decorators.model_validators)
                       and not cfg.get("strict") and cfg.get("extra") == "forbid"
                       and not cls.__private_attributes__)

    def build(self, fields: dict[str, Any]) -> pydantic.BaseModel:
        """The instance from ``fields``, or :class:`Slow` (``fields`` is left unchanged)."""
        if not self.usable or fields.keys() != self.names:
            raise Slow
        values = {k: check(fields[k]) for k, check in self.checks.items()}
        return construct_checked(self.cls, values, self.names)


# BaseModel's slots, set through their descriptors (no attribute lookup per message)
_SLOTS = pydantic.BaseModel.__dict__
_SET_DICT = _SLOTS["__dict__"].__set__
_SET_FIELDS_SET = _SLOTS["__pydantic_fields_set__"].__set__
_SET_EXTRA = _SLOTS["__pydantic_extra__"].__set__
_SET_PRIVATE = _SLOTS["__pydantic_private__"].__set__
_NEW = object.__new__


def construct_checked(cls: type[M], values: dict[str, Any], fields_set: Any) -> M:
    """An instance of ``cls`` holding ``values`` as they are: for values already checked
    against the model (no pydantic validation; what ``model_construct`` does, minus its
    defaults pass).  ``fields_set``: the names given (copied)."""
    m = _NEW(cls)
    _SET_DICT(m, values)
    _SET_FIELDS_SET(m, set(fields_set))
    _SET_EXTRA(m, None)
    _SET_PRIVATE(m, None)
    return m


_COMPILED: dict[type, Compiled] = {}


def compiled(cls: type[pydantic.BaseModel]) -> Compiled:
    c = _COMPILED.get(cls)
    if c is None:
        c = _COMPILED[cls] = Compiled(cls)
    return c

"""How results.json is read into frozen dataclasses: a generic reader and writer keyed by field name.

A part of the file is a frozen dataclass subclassing :class:`Part`, whose field names are the file's
keys and whose annotations say what each key holds (``float | None``, ``tuple[X, ...]``,
``dict[str, X]``, another :class:`Part`, :class:`~silentfail.eval.config.EvalConfig`). :meth:`Part._read`
checks every key against its annotation and converts it (lists to tuples, mappings to read-only ones,
NaN to None); a problem raises :class:`ShapeError` naming its key path (``per_task[3].aggregated``),
which :meth:`silentfail.eval.report.results.Results.from_dict` turns into one ``ValueError`` line.
:meth:`Part.to_dict` gives the file's dict back. The parts themselves are in :mod:`.results` and
:mod:`.dataset_profile`.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import types
import typing
from dataclasses import field
from typing import Any

import numpy as np

from ..config import EvalConfig

_ABSENT = {"absent": True}  # field metadata: the key may be missing (None then, and left out on writing)


def absent_field():
    """A field whose key may be missing from the file: None then, and left out on writing."""
    return field(default=None, metadata=_ABSENT)


class ShapeError(Exception):
    """A problem at a key path; :meth:`.results.Results.from_dict` turns it into one ValueError line."""


class Part:
    """Generic reading and writing of a frozen dataclass whose field names are the file's keys."""

    @classmethod
    def _read(cls, value, where: str):
        if not isinstance(value, typing.Mapping):
            raise ShapeError(f"{where or 'it'} must be a mapping, got {type(value).__name__}")
        hints = _hints(cls)
        kwargs = {}
        for f in dataclasses.fields(cls):
            if f.name not in value:
                if f.metadata.get("absent"):
                    continue
                raise ShapeError(f"{where or 'it'} lacks the key {f.name!r}")
            kwargs[f.name] = parse_value(hints[f.name], value[f.name], key_path(where, f.name))
        return cls(**kwargs)

    def to_dict(self) -> dict:
        """The part as its JSON dict (None where undefined; a key that may be missing is left out)."""
        return {
            f.name: dump_value(getattr(self, f.name))
            for f in dataclasses.fields(self)
            if not (f.metadata.get("absent") and getattr(self, f.name) is None)
        }


_HINTS: dict[type, dict] = {}


def key_path(where: str, name) -> str:
    """The key path of ``name`` inside ``where`` (``per_task[3].aggregated``); the top level is ``""``."""
    return f"{where}.{name}" if where else str(name)


def _hints(cls) -> dict:
    if cls not in _HINTS:
        _HINTS[cls] = typing.get_type_hints(cls)
    return _HINTS[cls]


# Element types of a list whose values, when each passes the test, are kept as they are.
_PLAIN = {
    float: lambda v: type(v) is float,
    int: lambda v: type(v) is int,
    str: lambda v: type(v) is str,
    float | None: lambda v: v is None or (type(v) is float and v == v),  # NaN is read as None
}


def parse_value(tp, value, where: str):
    """``value`` checked against the annotation ``tp`` and converted (tuples, read-only mappings)."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin is types.UnionType:  # X | None: the only union used here
        if value is None:
            return None
        inner = next(a for a in args if a is not type(None))
        out = parse_value(inner, value, where)
        return None if isinstance(out, float) and math.isnan(out) else out
    if tp is Any:
        return value
    if isinstance(tp, type) and issubclass(tp, Part):
        return tp._read(value, where)
    if tp is EvalConfig:
        return _config(value, where)
    if origin is tuple:
        if isinstance(value, str | bytes | typing.Mapping) or not isinstance(value, typing.Sequence):
            raise ShapeError(f"{where} must be a list, got {type(value).__name__}")
        if args[0] in _PLAIN and all(_PLAIN[args[0]](v) for v in value):
            return tuple(value)  # long columns of scores: nothing to convert
        return tuple(parse_value(args[0], v, f"{where}[{i}]") for i, v in enumerate(value))
    if origin is dict:
        if not isinstance(value, typing.Mapping):
            raise ShapeError(f"{where} must be a mapping, got {type(value).__name__}")
        return types.MappingProxyType(
            {str(k): parse_value(args[1], v, key_path(where, k)) for k, v in value.items()}
        )
    if tp is bool:
        if not isinstance(value, bool | np.bool_):
            raise ShapeError(f"{where} must be true or false, got {value!r}")
        return bool(value)
    if tp is int:
        if isinstance(value, bool | np.bool_) or not isinstance(value, numbers.Integral):
            raise ShapeError(f"{where} must be an integer, got {value!r}")
        return int(value)
    if tp is float:
        if isinstance(value, bool | np.bool_) or not isinstance(value, numbers.Real):
            raise ShapeError(f"{where} must be a number, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ShapeError(f"{where} must be a string, got {value!r}")
        return value
    raise TypeError(f"no reader for {tp!r} at {where}")  # a field annotated with a type not handled above


def _config(value, where: str) -> EvalConfig:
    if not isinstance(value, typing.Mapping):
        raise ShapeError(f"{where} must be a mapping, got {type(value).__name__}")
    for f in dataclasses.fields(EvalConfig):
        if f.name not in value:
            raise ShapeError(f"{where} lacks the key {f.name!r}")
    try:
        return EvalConfig.from_dict({f.name: value[f.name] for f in dataclasses.fields(EvalConfig)})
    except ValueError as err:
        raise ShapeError(f"{where}: {err}") from None


def dump_value(value):
    """A part, tuple, mapping or plain value as JSON-ready data (the inverse of :func:`parse_value`)."""
    if isinstance(value, Part | EvalConfig):
        return value.to_dict()
    if isinstance(value, tuple):
        return [dump_value(v) for v in value]
    if isinstance(value, typing.Mapping):
        return {k: dump_value(v) for k, v in value.items()}
    return value

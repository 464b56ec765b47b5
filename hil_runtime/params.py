"""Typed parameter schemas: dataclasses with units, ranges and docs in field metadata.

Every section of a config (and every plugin's ``params:``) is a dataclass whose
fields are declared with :func:`param`. :func:`build` turns a plain mapping from
YAML into an instance, collecting *all* problems (unknown keys, wrong types,
out-of-range values, missing required keys) as ``"<where>.<key>: <reason>"``
strings and raising one :class:`~hil_runtime.errors.ConfigError` for the lot.

Values are SI inside the code; a field whose YAML unit differs (bar, mm, kPa)
says so in ``unit`` and is converted at the edge by the caller, never here.
"""

from __future__ import annotations

import dataclasses
import math
import types
from collections.abc import Mapping
from typing import Any, TypeVar, Union, get_args, get_origin, get_type_hints

from .errors import ConfigError

T = TypeVar("T")

_MISSING = dataclasses.MISSING


def param(
    default: Any = _MISSING,
    *,
    unit: str = "",
    min: float | None = None,  # noqa: A002 - mirrors the YAML vocabulary
    max: float | None = None,  # noqa: A002
    min_exclusive: bool = False,
    choices: tuple[Any, ...] | None = None,
    doc: str = "",
    default_factory: Any = _MISSING,
) -> Any:
    """Declare a schema field with its unit, range and one-line doc."""
    meta = {
        "unit": unit,
        "min": min,
        "max": max,
        "min_exclusive": min_exclusive,
        "choices": choices,
        "doc": doc,
    }
    if default_factory is not _MISSING:
        return dataclasses.field(default_factory=default_factory, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def _type_name(tp: Any) -> str:
    origin = get_origin(tp)
    if origin in (Union, types.UnionType):
        return " or ".join(_type_name(a) for a in get_args(tp))
    if origin in (list, tuple):
        args = get_args(tp)
        inner = _type_name(args[0]) if args else "any"
        return f"list of {inner}"
    if origin in (dict, Mapping):
        return "mapping"
    if dataclasses.is_dataclass(tp):
        return "mapping"
    if tp is type(None):
        return "null"
    return getattr(tp, "__name__", str(tp))


def _convert(value: Any, tp: Any, where: str, problems: list[str]) -> Any:
    """Check/convert one value against a type; append problems, return value or None."""
    origin = get_origin(tp)
    if tp is Any:
        return value
    if origin in (Union, types.UnionType):
        args = get_args(tp)
        if value is None and type(None) in args:
            return None
        non_none = [a for a in args if a is not type(None)]
        sub: list[str] = []
        for a in non_none:
            sub = []
            out = _convert(value, a, where, sub)
            if not sub:
                return out
        problems.extend(sub if len(non_none) == 1 else [f"{where}: expected {_type_name(tp)}, got {value!r}"])
        return None
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, Mapping):
            problems.append(f"{where}: expected a mapping, got {type(value).__name__} {value!r}")
            return None
        return _build(tp, value, where, problems)
    if origin in (list, tuple):
        if not isinstance(value, (list, tuple)):
            problems.append(f"{where}: expected {_type_name(tp)}, got {type(value).__name__} {value!r}")
            return None
        args = get_args(tp)
        inner = args[0] if args else Any
        out = [_convert(v, inner, f"{where}[{i}]", problems) for i, v in enumerate(value)]
        return tuple(out) if origin is tuple else out
    if origin in (dict, Mapping):
        if not isinstance(value, Mapping):
            problems.append(f"{where}: expected a mapping, got {type(value).__name__} {value!r}")
            return None
        kt, vt = (get_args(tp) + (Any, Any))[:2]
        return {_convert(k, kt, f"{where}", problems): _convert(v, vt, f"{where}.{k}", problems) for k, v in value.items()}
    if tp is bool:
        if isinstance(value, bool):
            return value
        problems.append(f"{where}: expected true or false, got {value!r}")
        return None
    if tp is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        problems.append(f"{where}: expected an integer, got {value!r}")
        return None
    if tp is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            f = float(value)
            if not math.isfinite(f):
                problems.append(f"{where}: must be a finite number, got {value!r}")
                return None
            return f
        problems.append(f"{where}: expected a number, got {value!r}")
        return None
    if tp is str:
        if isinstance(value, str):
            return value
        problems.append(f"{where}: expected a string, got {value!r}")
        return None
    return value


def _check_range(value: Any, meta: Mapping[str, Any], where: str, problems: list[str]) -> None:
    unit = f" {meta['unit']}" if meta.get("unit") else ""
    choices = meta.get("choices")
    if choices is not None and value not in choices:
        problems.append(f"{where}: {value!r} is not one of {', '.join(map(str, choices))}")
        return
    values = value if isinstance(value, (list, tuple)) else [value]
    for v in values:
        if not isinstance(v, (int, float)) or isinstance(v, bool):
            continue
        lo, hi = meta.get("min"), meta.get("max")
        if lo is not None:
            if meta.get("min_exclusive") and not v > lo:
                problems.append(f"{where}: {v!r} out of range, must be > {lo}{unit}")
                return
            if v < lo:
                problems.append(f"{where}: {v!r} out of range, must be >= {lo}{unit}")
                return
        if hi is not None and v > hi:
            problems.append(f"{where}: {v!r} out of range, must be <= {hi}{unit}")
            return


def _build(cls: type[T], data: Mapping[str, Any], where: str, problems: list[str]) -> T | None:
    hints = get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    prefix = f"{where}." if where else ""
    for key in data:
        if key not in fields:
            valid = ", ".join(sorted(fields))
            problems.append(f"{prefix}{key}: unknown key; valid keys: {valid}")
    kwargs: dict[str, Any] = {}
    for name, f in fields.items():
        key_where = f"{prefix}{name}"
        if name not in data:
            if f.default is _MISSING and f.default_factory is _MISSING:
                problems.append(f"{key_where}: required key is missing")
            continue
        before = len(problems)
        value = _convert(data[name], hints[name], key_where, problems)
        if len(problems) == before:
            _check_range(value, f.metadata, key_where, problems)
            kwargs[name] = value
    try:
        obj = cls(**kwargs)
    except TypeError:
        return None
    except (ValueError, ConfigError) as exc:  # __post_init__ cross-field checks
        msgs = exc.problems if isinstance(exc, ConfigError) else [str(exc)]
        problems.extend(f"{where}: {m}" if where else m for m in msgs)
        return None
    return obj


def build(cls: type[T], data: Mapping[str, Any] | None, where: str = "") -> T:
    """Build a schema dataclass from a mapping, or raise ConfigError listing every problem.

    :param cls: the schema dataclass.
    :param data: the mapping read from YAML (``None`` means empty).
    :param where: dotted prefix for messages (e.g. ``"observer.params"``).
    :raises ConfigError: one line per problem, ``"<where>.<key>: <reason>"``.
    """
    problems: list[str] = []
    if data is None:
        data = {}
    if not isinstance(data, Mapping):
        raise ConfigError(f"{where or '<top>'}: expected a mapping, got {type(data).__name__} {data!r}")
    obj = _build(cls, data, where, problems)
    if problems or obj is None:
        raise ConfigError(problems or [f"{where}: invalid"])
    return obj


def to_dict(obj: Any) -> Any:
    """Plain-data view of a schema instance (for reports and ``--dump``)."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, (list, tuple)):
        return [to_dict(v) for v in obj]
    if isinstance(obj, dict):
        return {k: to_dict(v) for k, v in obj.items()}
    return obj


def describe(cls: type) -> list[tuple[str, str, Any, str, str]]:
    """(name, type, default, unit, doc) for each field: the config reference's rows."""
    hints = get_type_hints(cls)
    rows = []
    for f in dataclasses.fields(cls):
        default = f.default if f.default is not _MISSING else ("(required)" if f.default_factory is _MISSING else "(see below)")
        rows.append((f.name, _type_name(hints[f.name]), default, f.metadata.get("unit", ""), f.metadata.get("doc", "")))
    return rows


__all__ = ["param", "build", "to_dict", "describe"]

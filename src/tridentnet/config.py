"""Helpers shared by every component's frozen dataclass config: to and from plain dicts (JSON, checkpoints).

``from_dict`` is the one gate through which a config read from a file (a model file's metadata, a checkpoint,
``meta.json``) becomes a dataclass: unknown keys are refused, every value is checked against its field's type
(a whole number where an ``int`` belongs, a finite number where a ``float`` does, a known name where a
``Literal`` does) and against the range its field declares with :func:`bounded`. A file cannot make us build a
model with a million modes or a NaN resolution.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from typing import Any, TypeVar

from tridentnet.errors import TridentError

T = TypeVar("T")
MAX_SEQUENCE = 64  # the longest tuple any config holds (conv channels, ImageNet statistics) is 4


def bounded(default: Any, lo: float | None = None, hi: float | None = None, *, lo_open: bool = False) -> Any:
    """A dataclass field with its valid range: lo <= value <= hi (lo < value with ``lo_open``), checked by
    ``from_dict`` and by ``check_ranges``. For a tuple, the range bounds each element."""
    return dataclasses.field(default=default, metadata={"range": (lo, hi, lo_open)})


def to_dict(config: Any) -> dict[str, Any]:
    """A JSON-ready dict of a (nested) dataclass config."""
    return dataclasses.asdict(config)


def from_dict(cls: type[T], data: dict[str, Any], where: str = "") -> T:
    """Build dataclass ``cls`` from ``data``: nested dataclasses and tuples rebuilt, unknown keys refused, types
    and ranges checked. Errors name the field (``cvae.modes: expected ...``)."""
    if not isinstance(data, dict):
        raise TridentError(f"{where or cls.__name__}: expected a mapping, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = [str(k) for k in data if k not in fields]
    if unknown:
        raise TridentError(f"{where or cls.__name__}: unknown field(s) {sorted(unknown)[:5]}")
    kwargs = {}
    for key, value in data.items():
        name = f"{where}.{key}" if where else key
        kwargs[key] = _coerce(hints[key], value, name)
        _check_range(fields[key], kwargs[key], name)
    return cls(**kwargs)


def check_ranges(config: Any, where: str = "") -> None:
    """Check every declared range of a (nested) dataclass config built in code (``from_dict`` checks its own)."""
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        name = f"{where}.{f.name}" if where else f.name
        if dataclasses.is_dataclass(value):
            check_ranges(value, name)
        else:
            _check_range(f, value, name)


def _check_range(f: dataclasses.Field, value: Any, name: str) -> None:
    if "range" not in f.metadata or value is None:
        return
    lo, hi, lo_open = f.metadata["range"]
    for v in value if isinstance(value, tuple) else (value,):
        if (lo is not None and (v <= lo if lo_open else v < lo)) or (hi is not None and v > hi):
            low = "" if lo is None else f"{'>' if lo_open else '>='} {lo:g}"
            high = "" if hi is None else f"<= {hi:g}"
            raise TridentError(f"{name}: expected a value {' and '.join(p for p in (low, high) if p)}, got {v!r}")


def _shown(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


def _coerce(hint: Any, value: Any, name: str) -> Any:
    """``value`` as type ``hint``, or one clear error."""
    if hint is Any:
        return value
    if dataclasses.is_dataclass(hint):
        if not isinstance(value, dict):
            raise TridentError(f"{name}: expected a mapping, got {_shown(value)}")
        return from_dict(hint, value, name)  # type: ignore[arg-type]
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        return _coerce_union(typing.get_args(hint), value, name)
    if origin is typing.Literal:
        return _coerce_literal(typing.get_args(hint), value, name)
    if origin is tuple:
        return _coerce_tuple(typing.get_args(hint), value, name)
    if origin is dict:
        return _coerce_dict(typing.get_args(hint), value, name)
    scalar = _SCALARS.get(hint)
    return scalar(value, name) if scalar else value


def _coerce_union(args: tuple[Any, ...], value: Any, name: str) -> Any:
    if value is None and type(None) in args:
        return None
    errors = []
    for arg in args:
        if arg is type(None):
            continue
        try:
            return _coerce(arg, value, name)
        except TridentError as err:
            errors.append(str(err))
    raise TridentError(errors[0] if errors else f"{name}: unexpected {_shown(value)}")


def _coerce_literal(choices: tuple[Any, ...], value: Any, name: str) -> Any:
    if not isinstance(value, str | int) or isinstance(value, bool) or value not in choices:
        raise TridentError(f"{name}: expected one of {', '.join(map(str, choices))}, got {_shown(value)}")
    return value


def _coerce_tuple(args: tuple[Any, ...], value: Any, name: str) -> tuple[Any, ...]:
    if not isinstance(value, list | tuple):
        raise TridentError(f"{name}: expected a list, got {_shown(value)}")
    if len(value) > MAX_SEQUENCE:
        raise TridentError(f"{name}: expected at most {MAX_SEQUENCE} values, got {len(value)}")
    if len(args) == 2 and args[1] is Ellipsis:  # tuple[X, ...]
        args = (args[0],) * len(value)
    elif len(args) != len(value):
        raise TridentError(f"{name}: expected {len(args)} values, got {len(value)}")
    return tuple(_coerce(a, v, f"{name}[{i}]") for i, (a, v) in enumerate(zip(args, value, strict=True)))


def _coerce_dict(args: tuple[Any, ...], value: Any, name: str) -> dict[Any, Any]:
    if not isinstance(value, dict) or len(value) > MAX_SEQUENCE:
        raise TridentError(f"{name}: expected a mapping of at most {MAX_SEQUENCE} entries, got {_shown(value)}")
    key_type, value_type = args or (Any, Any)
    return {_coerce(key_type, k, name): _coerce(value_type, v, f"{name}.{k}") for k, v in value.items()}


def _as_bool(value: Any, name: str) -> bool:
    if not isinstance(value, bool):
        raise TridentError(f"{name}: expected true or false, got {_shown(value)}")
    return value


def _as_int(value: Any, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise TridentError(f"{name}: expected a whole number, got {_shown(value)}")
    return value


def _as_float(value: Any, name: str) -> float:
    try:
        number = float(value) if isinstance(value, int | float) and not isinstance(value, bool) else math.nan
    except OverflowError:  # an integer beyond any float
        number = math.nan
    if not math.isfinite(number):
        raise TridentError(f"{name}: expected a finite number, got {_shown(value)}")
    return number


def _as_str(value: Any, name: str) -> str:
    if not isinstance(value, str):
        raise TridentError(f"{name}: expected a string, got {_shown(value)}")
    return value


_SCALARS: dict[Any, typing.Callable[[Any, str], Any]] = {bool: _as_bool, int: _as_int, float: _as_float,
                                                         str: _as_str}

"""Config plumbing shared by every package: TOML files into frozen dataclasses, with named errors.

Configs are frozen dataclasses that validate themselves in ``__post_init__`` with the checks below, so a
bad value raises :class:`~uasim.errors.InputError` naming the field, the value and what is allowed,
whether the value came from Python, a TOML file or the command line.
"""

from __future__ import annotations

import dataclasses
import math
import os
import tomllib
import typing
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from uasim.errors import InputError
from uasim.fileio import open_input

__all__ = [
    "MAX_SEED",
    "check_choice",
    "check_finite",
    "check_inside_bounds",
    "check_positive",
    "check_range",
    "check_seed",
    "format_value",
    "from_mapping",
    "load_toml",
]

T = TypeVar("T")

# Seeds are stored as signed 64-bit integers (USD customLayerData, Parquet, numpy int64): 0 <= seed < 2**63.
MAX_SEED = 2**63 - 1
# Integers longer than this many digits are shown in messages in exponent form.
_MAX_INT_DIGITS = 24


def load_toml(path: str | os.PathLike) -> dict[str, Any]:
    """Read a TOML file; a missing, unreadable or malformed file raises InputError naming it."""
    path = Path(path)
    try:
        with open_input(path, "rb", kind="TOML file") as fh:
            return tomllib.load(fh)
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"file {str(path)!r} is not valid TOML: {exc}") from None


def format_value(value: Any) -> str:
    """``value`` as a message shows it: numbers short and readable, anything else as ``repr``.

    Floats (numpy's too) by their shortest round-trip form (``1e+308``, not 309 digits), integers in
    full up to 24 digits and in exponent form beyond, booleans and strings by ``repr``.
    """
    if isinstance(value, (bool, np.bool_)):
        return repr(bool(value))
    if isinstance(value, (int, np.integer)):
        digits = str(abs(int(value)))
        if len(digits) <= _MAX_INT_DIGITS:
            return str(int(value))
        return f"{'-' if value < 0 else ''}{digits[0]}.{digits[1:6]}e+{len(digits) - 1}"
    if isinstance(value, (float, np.floating)):
        return repr(float(value))
    return repr(value)


def check_finite(name: str, value: float) -> float:
    """Return ``value`` as float; raise if it is not a finite number."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a number, got {format_value(value)}") from None
    except OverflowError:  # an integer beyond float range
        raise InputError(f"{name} must be finite, got {format_value(value)}") from None
    if not math.isfinite(v):
        raise InputError(f"{name} must be finite, got {format_value(value)}")
    return v


def check_positive(name: str, value: float, *, allow_zero: bool = False) -> float:
    """Return ``value`` as float; raise unless it is finite and > 0 (>= 0 with ``allow_zero``)."""
    v = check_finite(name, value)
    if v < 0 or (v == 0 and not allow_zero):
        raise InputError(f"{name} must be {'>= 0' if allow_zero else '> 0'}, got {format_value(value)}")
    return v


def check_range(
    name: str,
    value: float,
    lo: float | None = None,
    hi: float | None = None,
    *,
    lo_open: bool = False,
    hi_open: bool = False,
) -> float:
    """Return ``value`` as float; raise unless lo <= value <= hi (strict where ``*_open``)."""
    v = check_finite(name, value)
    bad_lo = lo is not None and (v < lo or (lo_open and v == lo))
    bad_hi = hi is not None and (v > hi or (hi_open and v == hi))
    if bad_lo or bad_hi:
        left = "" if lo is None else f"{format_value(lo)} {'<' if lo_open else '<='} "
        right = "" if hi is None else f" {'<' if hi_open else '<='} {format_value(hi)}"
        raise InputError(f"{name} must satisfy {left}{name}{right}, got {format_value(value)}")
    return v


def check_seed(name: str, value: Any, *, source: str | None = None) -> int:
    """Return ``value`` as int; raise unless it is an integer with 0 <= value < 2**63.

    Every seed a user gives (a run's, a forest's, a render's, a sweep's root seed) passes here: USD
    metadata, Parquet columns and numpy's int64 hold at most 2**63 - 1. ``source`` (a file name) is
    named in the message when given.
    """
    ok = not isinstance(value, (bool, np.bool_)) and isinstance(value, (int, np.integer)) and 0 <= int(value) <= MAX_SEED
    if not ok:
        where = f" in {source}" if source else ""
        raise InputError(f"{name}{where} must be an integer with 0 <= {name} < 2**63, got {format_value(value)}")
    return int(value)


def check_inside_bounds(points_m: Any, bounds_m: Any, label: Callable[[int], str]) -> None:
    """Raise InputError naming the first point whose (x, y) lies outside the scene bounds ``bounds_m``.

    ``points_m``: (N, 3) positions, metres. ``bounds_m``: ``(xmin, ymin, xmax, ymax)`` or ``(xmin, ymin,
    zmin, xmax, ymax, zmax)``; only x and y are checked (flying above the scene's top is allowed).
    ``label(i)`` names point i in the message ("waypoint 3", "--pose", "trajectory frame at t = 2 s").
    """
    b = np.asarray(bounds_m, dtype=float).reshape(-1)
    if b.size == 6:
        b = b[[0, 1, 3, 4]]
    if b.size != 4 or not np.all(np.isfinite(b)):
        raise InputError(f"bounds_m must be (xmin, ymin, xmax, ymax) in metres, got {bounds_m!r}")
    xmin, ymin, xmax, ymax = b.tolist()
    pts = np.asarray(points_m, dtype=float).reshape(-1, 3)
    x, y = pts[:, 0], pts[:, 1]
    outside = np.flatnonzero(~((x >= xmin) & (x <= xmax) & (y >= ymin) & (y <= ymax)))
    if len(outside):
        i = int(outside[0])
        shown = f"[{xmin:g}, {ymin:g}, {xmax:g}, {ymax:g}] (xmin, ymin, xmax, ymax in m)"
        where = ", ".join(format_value(float(v)) for v in pts[i])
        raise InputError(f"{label(i)} ({where}) is outside the scene bounds {shown}")


def check_choice(name: str, value: Any, options: Iterable[Any]) -> Any:
    """Return ``value``; raise unless it is one of ``options`` (the error lists them)."""
    options = list(options)
    if value not in options:
        raise InputError(f"unknown {name} {format_value(value)}; choose one of: {', '.join(map(str, options))}")
    return value


def _coerce(name: str, value: Any, annotation: Any) -> Any:
    """Convert a TOML value to the field's annotated type where that is unambiguous."""
    origin = typing.get_origin(annotation)
    if annotation is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if annotation in (float, int, str, bool):
        ok = isinstance(value, annotation) and not (annotation is not bool and isinstance(value, bool))
        if not ok:
            raise InputError(f"{name} must be {annotation.__name__}, got {format_value(value)}")
        return value
    if origin is tuple and isinstance(value, list):
        args = typing.get_args(annotation)
        item = args[0] if args else Any
        if item in (float, int, str):
            return tuple(_coerce(f"{name}[{i}]", v, item) for i, v in enumerate(value))
        return tuple(value)
    if origin is typing.Literal:
        return check_choice(name, value, typing.get_args(annotation))
    return value


def from_mapping(cls: type[T], data: Mapping[str, Any], *, source: str = "config", **extra: Any) -> T:
    """Build the frozen dataclass ``cls`` from ``data``; unknown keys and wrong types are named errors.

    ``source`` says where the data came from (a file name) for the messages. Keyword arguments in
    ``extra`` override ``data`` (command-line flags win over a file).
    """
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    hints = typing.get_type_hints(cls)
    merged = {**data, **{k: v for k, v in extra.items() if v is not None}}
    unknown = sorted(set(merged) - set(fields))
    if unknown:
        raise InputError(
            f"unknown key {unknown[0]!r} in {source}; allowed keys: {', '.join(sorted(fields))}"
        )
    required = [
        name for name, f in fields.items()
        if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING and name not in merged
    ]
    if required:
        raise InputError(f"{source} is missing required key(s): {', '.join(required)}")
    kwargs = {k: _coerce(k, v, hints.get(k, Any)) for k, v in merged.items()}
    try:
        return cls(**kwargs)
    except InputError:
        raise
    except TypeError as exc:
        raise InputError(f"bad {source}: {exc}") from None

"""The sensor registry: sensor files (TOML) and presets into frozen config dataclasses.

A sensor file names its ``type`` (``"lidar"``, ``"camera"``, ``"depth_camera"``; ``"imu"`` and
``"gnss"`` belong to :mod:`uasim.flightsim.navsensors`), optionally a ``preset = "<name>"`` whose fields it
overrides, and any config field by name. ``name`` defaults to the file stem (so a preset is named after
its file). Presets are the files in ``scenes/data/sensors/``.

Every config class is a frozen dataclass with at least ``name, type, mass_kg, power_w, rate_hz,
mount_xyz_m, mount_rpy_deg`` and a method ``body_from_sensor() -> (4, 4)``; it is built with
:func:`uasim.config.from_mapping`, so an unknown key is named in the error. The classes are imported
only when a sensor of their type is loaded (``SENSOR_TYPES`` maps type -> ``"module:Class"``).
"""

from __future__ import annotations

import dataclasses
import importlib
import os
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from uasim.config import check_choice, load_toml
from uasim.config import from_mapping as _from_mapping
from uasim.errors import InputError

__all__ = [
    "NAV_TYPES",
    "PRESET_DIR",
    "SENSOR_TYPES",
    "all_presets",
    "check_sensor_name",
    "list_presets",
    "load_sensor",
    "preset_names",
    "sensor_class",
    "sensor_from_mapping",
    "sensor_summary",
]

SENSOR_TYPES: dict[str, str] = {
    "lidar": "uasim.scenes.lidar:LidarConfig",
    "camera": "uasim.scenes.camera:CameraConfig",
    "depth_camera": "uasim.scenes.camera:CameraConfig",
}
NAV_TYPES = ("imu", "gnss", "oracle")  # loaded by flightsim.navsensors
PRESET_DIR = Path(__file__).resolve().parent / "data" / "sensors"
_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")


def check_sensor_name(name: Any) -> str:
    """Return ``name`` if it is usable as a file name (letters, digits, ``._-``); raise otherwise.

    Sensor names become output file and folder names (``DIR/<name>.ply``), hence the restriction.
    """
    if not isinstance(name, str) or not _NAME_RE.match(name):
        raise InputError(
            f"sensor name must be letters, digits, '.', '_' or '-' (starting with a letter or digit), got {name!r}"
        )
    return name


def sensor_class(sensor_type: str) -> type:
    """The config class of a scenes sensor type (imported on first use)."""
    check_choice("sensor type", sensor_type, list(SENSOR_TYPES))
    module, attr = SENSOR_TYPES[sensor_type].split(":")
    return getattr(importlib.import_module(module), attr)


def preset_names() -> list[str]:
    """Names of the scenes sensor presets (the stems of ``scenes/data/sensors/*.toml``), sorted."""
    return sorted(p.stem for p in PRESET_DIR.glob("*.toml"))


def _nav_module():
    """``uasim.flightsim.navsensors`` or None while it is not installed (it is optional to scenes)."""
    try:
        return importlib.import_module("uasim.flightsim.navsensors")
    except ImportError:
        return None


def _nav_preset_names() -> list[str]:
    nav = _nav_module()
    if nav is None:
        return []
    return nav.preset_names()


def _all_names_text() -> str:
    return ", ".join(preset_names() + _nav_preset_names())


def _resolve_mapping(path: Path, chain: tuple[str, ...]) -> dict[str, Any]:
    """Read a sensor file, merging it over its ``preset`` (recursively; cycles are an error)."""
    data = dict(load_toml(path))
    preset = data.pop("preset", None)
    if preset is None:
        return data
    if not isinstance(preset, str):
        raise InputError(f"preset in {str(path)!r} must be a preset name (a string), got {preset!r}")
    if preset in chain:
        raise InputError(f"preset cycle in {str(path)!r}: {' -> '.join(chain + (preset,))}")
    if preset not in preset_names():
        raise InputError(f"unknown preset {preset!r} in {str(path)!r}; presets: {', '.join(preset_names())}")
    base = _resolve_mapping(PRESET_DIR / f"{preset}.toml", chain + (preset,))
    base.pop("name", None)  # the file's own name (or stem) wins over the preset's
    if "type" in data and "type" in base and data["type"] != base["type"]:
        raise InputError(
            f"type {data['type']!r} in {str(path)!r} does not match preset {preset!r} of type {base['type']!r}"
        )
    return {**base, **data}


def _is_nav_file(raw: Mapping[str, Any]) -> bool:
    """Whether a sensor file describes an IMU / GNSS (by its type, or a preset only flightsim has)."""
    if "type" in raw:
        return raw["type"] in NAV_TYPES
    preset = raw.get("preset")
    return isinstance(preset, str) and preset not in preset_names() and preset in _nav_preset_names()


def sensor_from_mapping(data: Mapping[str, Any], *, source: str = "sensor config", name: str | None = None):
    """Build a scenes sensor config from a mapping that has a ``type`` key (``name`` defaults to ``name``)."""
    data = dict(data)
    if "type" not in data:
        raise InputError(
            f"{source} has no 'type'; choose one of: {', '.join(list(SENSOR_TYPES) + list(NAV_TYPES))}"
        )
    sensor_type = data["type"]
    if sensor_type in NAV_TYPES:
        raise InputError(f"{source}: type {sensor_type!r} sensors are loaded by flightsim.navsensors, not scenes")
    cls = sensor_class(sensor_type)
    if name is not None:
        data.setdefault("name", name)
    return _from_mapping(cls, data, source=source)


def load_sensor(name_or_path: str | os.PathLike):
    """A sensor config from a TOML file path or a preset name.

    A path (an existing file, or anything ending in ``.toml``) is read, merged over its ``preset`` and
    built; ``name`` defaults to the file stem. Anything else is a preset name: the scenes presets, then
    flightsim's navigation-sensor presets. Unknown names, files, keys and values raise InputError.
    """
    text = os.fspath(name_or_path)
    path = Path(text)
    if path.exists() or text.endswith(".toml"):
        raw = load_toml(path)
        if _is_nav_file(raw):
            nav = _nav_module()
            if nav is None:
                raise InputError(f"{text!r} is a navigation sensor ({raw.get('type')!r}), which needs flightsim.navsensors")
            return nav.load_nav_sensor(path)
        data = _resolve_mapping(path, ())
        return sensor_from_mapping(data, source=repr(text), name=path.stem)
    if text in preset_names():
        data = _resolve_mapping(PRESET_DIR / f"{text}.toml", (text,))
        return sensor_from_mapping(data, source=f"preset {text!r}", name=text)
    if text in _nav_preset_names():
        return _nav_module().load_nav_sensor(text)
    raise InputError(f"unknown sensor {text!r}; presets: {_all_names_text()} (or give a .toml file)")


def list_presets() -> list:
    """Every scenes sensor preset (LIDARs and cameras) as a config, sorted by name."""
    return [load_sensor(name) for name in preset_names()]


def all_presets() -> list:
    """The scenes presets followed by flightsim's navigation-sensor presets (IMU, GNSS) when installed."""
    nav = _nav_module()
    return list_presets() + (list(nav.list_presets()) if nav is not None else [])


def _json_value(value: Any) -> Any:
    if isinstance(value, (list, tuple)):
        return [_json_value(v) for v in value]
    if isinstance(value, dict):
        return {str(k): _json_value(v) for k, v in value.items()}
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    return str(value)


def sensor_fields(config) -> dict[str, Any]:
    """Every field of a sensor config by name, JSON-ready (the values the sensor really runs with)."""
    if not dataclasses.is_dataclass(config):
        return {}
    return {f.name: _json_value(getattr(config, f.name)) for f in dataclasses.fields(config)}


def sensor_summary(config) -> dict[str, Any]:
    """A JSON-ready summary of any sensor config: name, type, key parameters, mass, power, rate, and
    ``fields``: every field of the config (:func:`sensor_fields`), realism settings included.

    Key parameters come from the config's own ``summary()`` method when it has one.
    """
    if callable(getattr(config, "summary", None)):
        params = dict(config.summary())
    elif dataclasses.is_dataclass(config):  # a config without summary(): its other plain fields
        skip = {"name", "type", "mass_kg", "power_w", "rate_hz", "mount_xyz_m", "mount_rpy_deg"}
        params = {f.name: getattr(config, f.name) for f in dataclasses.fields(config)
                  if f.name not in skip and isinstance(getattr(config, f.name), (int, float, str, bool))}
    else:
        params = {}
    return {
        "name": str(getattr(config, "name", "")),
        "type": str(getattr(config, "type", type(config).__name__)),
        "mass_kg": float(getattr(config, "mass_kg", float("nan"))),
        "power_w": float(getattr(config, "power_w", float("nan"))),
        "rate_hz": float(getattr(config, "rate_hz", float("nan"))),
        "parameters": dict(params),
        "fields": sensor_fields(config),
    }

"""Commands whose ``--help`` ends with the shipped preset names, read only when the help is shown.

The names come from the packages' own listing functions, which read the data folders' file names and
import numpy at most: ``uasim fly --help`` loads neither Open3D nor USD.
"""

from __future__ import annotations

import textwrap
from collections.abc import Callable, Mapping

import click


class PresetsCommand(click.Command):
    """A click command whose help ends with a section "Shipped presets": one row per option,
    ``presets = {"--mission": mission_names, ...}``, each function called at help time."""

    def __init__(self, *args, presets: Mapping[str, Callable[[], list[str]]], **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.presets = dict(presets)

    def format_epilog(self, ctx, formatter) -> None:
        super().format_epilog(ctx, formatter)
        label_w = max(len(k) for k in self.presets) + 2
        with formatter.section("Shipped presets"):
            indent = " " * formatter.current_indent
            width = max(formatter.width - formatter.current_indent - label_w, 20)
            for label, names in self.presets.items():
                # Whole names per line: preset names hold hyphens, which click's wrapping would break at.
                lines = textwrap.wrap(", ".join(names()), width, break_on_hyphens=False) or [""]
                formatter.write(f"{indent}{label:<{label_w}}{lines[0]}\n")
                for line in lines[1:]:
                    formatter.write(f"{indent}{'':<{label_w}}{line}\n")


def mission_names() -> list[str]:
    from uasim.flightsim.mission import list_missions

    return list_missions()


def aircraft_names() -> list[str]:
    from uasim.flightsim.aircraft import list_aircraft

    return list_aircraft()


def render_sensor_names() -> list[str]:
    """The presets ``uasim render`` takes: LIDARs and cameras."""
    from uasim.scenes.sensors import preset_names

    return preset_names()


def sensor_names() -> list[str]:
    """The presets ``uasim fly`` takes: LIDARs, cameras, and the IMU, GNSS and oracle."""
    from uasim.flightsim.navsensors import preset_names as nav_names

    return sorted(render_sensor_names() + nav_names())

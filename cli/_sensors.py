"""``uasim sensors``: the sensor presets (LIDARs, cameras, IMU/GNSS) with key parameters, mass and power."""

from __future__ import annotations

import click


@click.group("sensors")
def sensors():
    """Sensor presets."""


@sensors.command("list")
@click.option("--json", "as_json", is_flag=True, help="Print a JSON list instead of a table.")
def list_(as_json):
    """List every sensor preset: type, key parameters, mass [kg] and power [W]."""
    import json

    from uasim.scenes.sensors import all_presets, sensor_summary

    rows = [sensor_summary(cfg) for cfg in all_presets()]
    if as_json:
        click.echo(json.dumps(rows, indent=2))
        return
    width = max([len(r["name"]) for r in rows] + [4])
    click.echo(f"{'name':<{width}}  {'type':<12}  {'mass_kg':>7}  {'power_w':>7}  {'rate_hz':>7}  parameters")
    for r in rows:
        params = ", ".join(f"{k}={_fmt(v)}" for k, v in r["parameters"].items())
        click.echo(f"{r['name']:<{width}}  {r['type']:<12}  {r['mass_kg']:>7.3g}  {r['power_w']:>7.3g}  "
                   f"{r['rate_hz']:>7.3g}  {params}")


def _fmt(value) -> str:
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_fmt(v) for v in value) + "]"
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)

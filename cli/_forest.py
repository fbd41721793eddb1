"""``uasim forest``: generate forest scenes."""

from __future__ import annotations

import json

import click


@click.group()
def forest() -> None:
    """Generate forest scenes (USD)."""


@forest.command()
@click.option("-o", "--output", "output", required=True, type=click.Path(dir_okay=False),
              help="Output USD file (.usda, .usdc or .usd).")
@click.option("--size", nargs=2, type=float, default=None, metavar="W H",
              help="Region width and depth in metres [default: 1000 1000].")
@click.option("--density", type=float, default=None, help="Tree density, trees/m^2 [default: 0.001].")
@click.option("--process", default=None, help="cells | poisson | thomas | matern-hardcore [default: cells].")
@click.option("--species", default=None, help="Comma-separated species: conifer, palm, broadleaf [default: conifer].")
@click.option("--seed", type=int, default=None, help="Root seed [default: 0].")
@click.option("--density-map", default=None, type=click.Path(dir_okay=False),
              help="Grayscale image scaling the density (row 0 = north).")
@click.option("--clearing-radius", type=float, default=None, help="Tree-free radius around the origin, m.")
@click.option("--terrain-relief", type=float, default=None, help="Peak-to-peak ground relief, m [default: 0].")
@click.option("--config", "config_path", default=None, type=click.Path(dir_okay=False),
              help="TOML file with the same fields (size_m, density_per_m2, process, species, seed, ...); flags win.")
@click.option("--json", "as_json", is_flag=True, help="Print the scene summary as JSON.")
@click.option("--quiet", is_flag=True, help="No progress on stderr.")
def generate(output, size, density, process, species, seed, density_map, clearing_radius, terrain_relief,
             config_path, as_json, quiet) -> None:
    """Generate a forest and write it as a USD scene."""
    from uasim.forestgen.forest import forest_config_from_file, generate_forest
    from uasim.forestgen.usd import scene_info, write_usd

    config = forest_config_from_file(
        config_path,
        size_m=tuple(size) if size else None,
        density_per_m2=density,
        process=process,
        species=tuple(s.strip() for s in species.split(",")) if species is not None else None,
        seed=seed,
        density_map=density_map,
        clearing_radius_m=clearing_radius,
        terrain_relief_m=terrain_relief,
    )
    from uasim.cli._progress import PhaseReporter
    from uasim.fileio import check_parent_writable

    check_parent_writable(output)
    with PhaseReporter(enabled=not quiet) as phase:
        write_usd(generate_forest(config, phase=phase), output, phase=phase)
        phase("reading the scene summary back")
        info = scene_info(output)
    click.echo(json.dumps(info, indent=2) if as_json else format_info(info))


def format_info(info: dict) -> str:
    """Human-readable scene summary."""
    lines = [f"scene     {info['path']}"]
    species = ", ".join(f"{k} {v}" for k, v in sorted(info["species"].items())) or "none"
    lines.append(f"trees     {info['trees']} ({species})")
    lines.append(f"triangles {info['triangles']:,} (as instanced; static {info['triangles_static']:,})")
    if info["bounds_m"]:
        x0, y0, x1, y1 = info["bounds_m"]
        lines.append(f"bounds    x {x0:g}..{x1:g} m, y {y0:g}..{y1:g} m ({info['area_m2']:,.0f} m^2)")
    if info["density_per_m2"] is not None:
        lines.append(f"density   {info['density_per_m2']:.6g} trees/m^2")
    if info.get("classes"):
        lines.append("classes   " + ", ".join(f"{k} {v:,}" for k, v in sorted(info["classes"].items())))
    if info["generator"]:
        params = ", ".join(f"{k}={v}" for k, v in info["generator"].items())
        lines.append(f"generator {params}")
    lines.append(f"file      {info['file_bytes']:,} bytes, upAxis {info['up_axis']}, metersPerUnit {info['meters_per_unit']:g}")
    return "\n".join(lines)

"""``uasim scene``: inspect scenes."""

from __future__ import annotations

import json

import click


@click.group()
def scene() -> None:
    """Inspect scenes."""


@scene.command()
@click.argument("scene_path", metavar="SCENE", type=click.Path(dir_okay=False))
@click.option("--json", "as_json", is_flag=True, help="Print the summary as a JSON object.")
def info(scene_path, as_json) -> None:
    """Tree count per species, triangle count, bounds, density and generator parameters of SCENE.

    SCENE is a USD file, or an OBJ, PLY, GLB or glTF file (triangles, bounds and classes)."""
    from uasim.cli._forest import format_info
    from uasim.scenes.files import scene_info

    result = scene_info(scene_path)
    click.echo(json.dumps(result, indent=2) if as_json else format_info(result))

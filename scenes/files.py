"""Scene files without Open3D: the formats, the path check, mesh files read into triangles, summaries.

- :func:`check_scene_path`: a scene path must exist, be a file and have a known suffix (USD or mesh).
- :func:`read_mesh_file`: OBJ, PLY, GLB and glTF through trimesh, one :class:`MeshPart` per scene-graph
  node, in world coordinates (ENU, Z up, metres). glTF is Y-up by its specification and is turned Z-up;
  OBJ and PLY are taken as Z-up metres. The class is the node name (:func:`class_from_name`). A file
  trimesh cannot read, or whose faces name vertices it lacks, raises InputError naming the file.
- :func:`scene_info`: the summary ``uasim scene info`` prints, for USD (:func:`uasim.forestgen.usd.scene_info`)
  and mesh files alike (triangles, bounds and classes; a mesh file holds no forest).

:mod:`uasim.scenes.loading` builds ray-castable scenes from what this module reads.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from uasim.errors import InputError
from uasim.scenes.materials import Material, default_material

__all__ = ["MESH_SUFFIXES", "USD_SUFFIXES", "MeshPart", "check_scene_path", "class_from_name", "read_mesh_file",
           "scene_info"]

USD_SUFFIXES = (".usd", ".usda", ".usdc", ".usdz")
MESH_SUFFIXES = (".obj", ".ply", ".glb", ".gltf")

# The Y-up to Z-up turn: +90 degrees about x, (x, y, z) -> (x, -z, y).
Z_FROM_Y = np.array([[1.0, 0, 0, 0], [0, 0, -1, 0], [0, 1, 0, 0], [0, 0, 0, 1]])

_SUFFIX = re.compile(r"[._]\d+$")


def check_scene_path(path: str | os.PathLike) -> Path:
    """``path`` as a Path; InputError unless it names an existing file of a known scene format."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in USD_SUFFIXES + MESH_SUFFIXES:
        raise InputError(
            f"scene {str(path)!r} has an unknown format {suffix or '(no suffix)'!r}; "
            f"allowed: {', '.join(USD_SUFFIXES + MESH_SUFFIXES)}"
        )
    if not path.exists():
        raise InputError(f"scene {str(path)!r} does not exist")
    if not path.is_file():
        raise InputError(f"scene {str(path)!r} is not a file")
    return path


def class_from_name(name: str) -> str:
    """A class from a prim or node name: lower case, a trailing numeric suffix dropped."""
    return _SUFFIX.sub("", name).lower() or "default"


@dataclass(frozen=True)
class MeshPart:
    """The triangles of one scene-graph node of a mesh file, in world coordinates.

    vertices (V, 3) float64 metres; faces (F, 3) int64 into them (counter-clockwise seen from outside);
    uv (F, 3, 2) float32 per-corner texture coordinates, NaN where the file has none.
    """

    name: str
    class_name: str
    material: Material
    vertices: np.ndarray
    faces: np.ndarray
    uv: np.ndarray


def _bad_file(path: Path, exc: BaseException) -> InputError:
    kind = path.suffix.lower().lstrip(".").upper()
    if isinstance(exc, IndexError):
        why = "a face refers to a vertex that the file does not have"
    else:
        lines = str(exc).strip().splitlines()
        why = lines[0].strip() if lines else type(exc).__name__
    return InputError(f"cannot open scene {str(path)!r}: not a valid {kind} file ({why})")


def read_mesh_file(path: str | os.PathLike) -> list[MeshPart]:
    """The triangles of an OBJ, PLY, GLB or glTF file, one :class:`MeshPart` per node (sorted by node).

    Raises InputError naming the file when trimesh cannot read it, a face names a missing vertex, or a
    vertex is not finite. Parts without faces are left out (the list may be empty).
    """
    import trimesh

    path = Path(path)
    try:
        loaded = trimesh.load(str(path), force="scene")
        return _parts(path, loaded)
    except InputError:
        raise
    except Exception as exc:  # trimesh raises many kinds for a bad file  # noqa: BLE001
        raise _bad_file(path, exc) from None


def _parts(path: Path, loaded) -> list[MeshPart]:
    fix = Z_FROM_Y if path.suffix.lower() in (".glb", ".gltf") else np.eye(4)
    parts = []
    for node in sorted(loaded.graph.nodes_geometry):
        transform, geom_name = loaded.graph[node]
        mesh = loaded.geometry.get(geom_name)
        faces = getattr(mesh, "faces", None)
        if mesh is None or faces is None or len(faces) == 0:
            continue
        local = np.asarray(mesh.vertices, np.float64)
        faces = np.asarray(faces, np.int64)
        if faces.min() < 0 or faces.max() >= len(local):
            raise IndexError(f"face index out of range in node {node!r}")
        if not np.isfinite(local).all():
            raise InputError(f"cannot open scene {str(path)!r}: node {str(node)!r} has vertices that are not finite")
        world = fix @ np.asarray(transform, np.float64)
        vertices = local @ world[:3, :3].T + world[:3, 3]
        if np.linalg.det(world[:3, :3]) < 0:
            faces = faces[:, [0, 2, 1]]
        class_name = class_from_name(str(node))
        uv = getattr(mesh.visual, "uv", None)
        if uv is not None and len(uv) == len(mesh.vertices):
            uv = np.asarray(uv, np.float32)[faces]
        else:
            uv = np.full((len(faces), 3, 2), np.nan, np.float32)
        parts.append(MeshPart(str(node), class_name, _trimesh_material(path, mesh, class_name), vertices, faces, uv))
    return parts


# MTL keys that give a material's LIDAR reflectance: HELIOS++'s, and uasim's own name for it.
MTL_REFLECTANCE_KEYS = ("helios_reflectance", "uasim_reflectance")


def _mtl_reflectance(path: Path, mat) -> float | None:
    """The reflectance an MTL material states (``helios_reflectance`` or ``uasim_reflectance``), or None."""
    extra = getattr(mat, "kwargs", None) or {}
    for key in MTL_REFLECTANCE_KEYS:
        if key in extra:
            raw = extra[key]
            text = " ".join(map(str, raw)) if isinstance(raw, (list, tuple)) else str(raw)
            try:
                value = float(text)
            except ValueError:
                value = float("nan")
            if not 0.0 <= value <= 1.0:
                raise InputError(f"cannot open scene {str(path)!r}: material {getattr(mat, 'name', '?')!r} has "
                                 f"{key} {text!r}; it must be a number in [0, 1]")
            return value
    return None


def _trimesh_material(path: Path, mesh, class_name: str) -> Material:
    """A Material from a trimesh visual: albedo from the PBR baseColorFactor or the simple diffuse colour,
    reflectance from the MTL's ``helios_reflectance`` / ``uasim_reflectance``; the class default for
    whatever is missing."""
    base = default_material(class_name)
    mat = getattr(getattr(mesh, "visual", None), "material", None)
    color = None
    for attr in ("baseColorFactor", "diffuse"):
        value = getattr(mat, attr, None) if mat is not None else None
        if value is not None:
            color = np.asarray(value, np.float64).ravel()[:3]
            break
    reflectance = _mtl_reflectance(path, mat) if mat is not None else None
    if (color is None or len(color) < 3) and reflectance is None:
        return base
    if color is None or len(color) < 3:
        albedo = base.albedo
    else:
        if color.max() > 1.0:  # trimesh keeps colours as 0..255
            color = color / 255.0
        albedo = tuple(float(c) for c in np.clip(color, 0.0, 1.0))
    name = str(getattr(mat, "name", None) or base.name)
    return Material(name, albedo, base.reflectance if reflectance is None else reflectance, base.double_sided)


def scene_info(path: str | os.PathLike) -> dict[str, Any]:
    """Summary of a scene file: for USD :func:`uasim.forestgen.usd.scene_info`; for a mesh file the same keys
    (no trees, no generator; Z up in metres as :func:`read_mesh_file` takes it) plus ``classes``
    (triangles per class)."""
    path = check_scene_path(path)
    if path.suffix.lower() in USD_SUFFIXES:
        from uasim.forestgen.usd import scene_info as usd_scene_info

        return usd_scene_info(path)
    parts = read_mesh_file(path)
    if not parts:
        raise InputError(f"scene {str(path)!r} has no geometry")
    classes: dict[str, int] = {}
    for part in parts:
        classes[part.class_name] = classes.get(part.class_name, 0) + len(part.faces)
    points = np.concatenate([p.vertices[p.faces.ravel()] for p in parts])
    lo, hi = points.min(axis=0), points.max(axis=0)
    bounds = [float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])]
    triangles = int(sum(len(p.faces) for p in parts))
    return {
        "path": str(path),
        "trees": 0,
        "species": {},
        "triangles": triangles,
        "triangles_static": triangles,
        "triangles_per_prototype": {},
        "bounds_m": bounds,
        "area_m2": (bounds[2] - bounds[0]) * (bounds[3] - bounds[1]),
        "density_per_m2": None,
        "generator": {},
        "seed": None,
        "uasim_version": None,
        "up_axis": "Z",
        "meters_per_unit": 1.0,
        "file_bytes": os.path.getsize(path),
        "classes": classes,
    }

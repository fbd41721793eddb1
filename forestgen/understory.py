"""Understory and deadwood: shrubs, fallen logs and rocks, placed as instances with their own classes.

Each kind is one prototype mesh set at reference size (base at the origin, +z up, metres), scaled per
instance by a lognormal factor (median 1, sigma 0.25, truncated at +-3 sigma) and turned by a random yaw:

- ``shrub`` (class ``shrub``): a few stems and leaf quads (0.12 m) uniform in a spheroid 1.8 m wide
  and 1.2 m tall centred 0.7 m up, spherical leaf angles, leaf area 3 x its crown projection (an
  estimate for a hazel- or beech-sapling-like bush);
- ``log`` (class ``deadwood``): a fallen stem 5 m long, 0.36 m across, lying on the ground;
- ``rock`` (class ``rock``): a boulder about 1 m across, a flattened icosphere with its surface pushed
  in and out by hashed noise, sunk 0.1 m into the ground.

Dimensions are modelling choices, not from a survey.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
import trimesh

__all__ = ["CLASSES", "KINDS", "Understory", "place_understory", "understory_meshes"]

KINDS = ("shrub", "log", "rock")
CLASSES = {"shrub": "shrub", "log": "deadwood", "rock": "rock"}
_SCALE_SIGMA = 0.25
_SHRUB_RADIUS_M, _SHRUB_HALF_HEIGHT_M, _SHRUB_CENTRE_M = 0.9, 0.6, 0.7
_SHRUB_LEAF_SIDE_M, _SHRUB_LAI = 0.12, 3.0
_LOG_LENGTH_M, _LOG_RADIUS_M = 5.0, 0.18
_ROCK_RADIUS_M, _ROCK_FLATTEN, _ROCK_SINK_M = 0.5, 0.6, 0.1


@dataclass(frozen=True)
class Understory:
    """Placed understory objects: ``kind`` (N,) str (one of KINDS), ``x_m, y_m, base_z_m, yaw_rad,
    scale`` (N,) float64."""

    kind: np.ndarray
    x_m: np.ndarray
    y_m: np.ndarray
    base_z_m: np.ndarray
    yaw_rad: np.ndarray
    scale: np.ndarray

    @property
    def count(self) -> int:
        """How many objects were placed."""
        return int(self.kind.size)

    @property
    def id(self) -> np.ndarray:
        """Object ids (N,) int64: 0, 1, ... in placement order."""
        return np.arange(self.count, dtype=np.int64)


def place_understory(rng: np.random.Generator, bounds_m, densities_per_m2: dict[str, float], terrain) -> Understory:
    """Poisson placement of each kind at its density (objects/m^2) over ``bounds_m``, on ``terrain``."""
    from uasim.forestgen.points import poisson
    from uasim.forestgen.species import _truncated_standard_normal

    parts = []
    for kind in KINDS:
        density = float(densities_per_m2.get(kind, 0.0))
        if density <= 0.0:
            continue
        xy = poisson(rng, bounds_m, density)
        n = len(xy)
        scale = np.exp(_SCALE_SIGMA * _truncated_standard_normal(rng, n, 3.0))
        parts.append((np.full(n, kind), xy, rng.uniform(0.0, 2.0 * math.pi, n), scale))
    if not parts:
        empty = np.zeros(0)
        return Understory(np.array([], dtype="<U5"), empty, empty, empty, empty, empty)
    kind = np.concatenate([p[0] for p in parts])
    xy = np.concatenate([p[1] for p in parts])
    return Understory(kind, xy[:, 0].copy(), xy[:, 1].copy(), terrain.height_at(xy),
                      np.concatenate([p[2] for p in parts]), np.concatenate([p[3] for p in parts]))


def _rock() -> trimesh.Trimesh:
    from uasim.forestgen.textures import hash01

    sphere = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
    v = np.asarray(sphere.vertices)
    # Lumps: hashed values on a coarse lattice of the direction, a deterministic shape.
    cell = np.floor((v + 1.0) * 2.0).astype(np.int64)
    lumps = hash01(cell[:, 0], cell[:, 1], cell[:, 2], 0x60C4)
    r = _ROCK_RADIUS_M * (0.8 + 0.4 * lumps)
    pts = v * r[:, None] * np.array([1.0, 1.0, _ROCK_FLATTEN])
    pts[:, 2] += _ROCK_FLATTEN * _ROCK_RADIUS_M - _ROCK_SINK_M
    rock = trimesh.Trimesh(vertices=pts, faces=sphere.faces, process=False)
    uv = 0.5 + 0.5 * v[:, :2]
    return trimesh.Trimesh(vertices=pts, faces=sphere.faces, vertex_normals=rock.vertex_normals,
                           visual=trimesh.visual.TextureVisuals(uv=uv), process=False, validate=False)


def _log() -> trimesh.Trimesh:
    from uasim.forestgen.species import _closed_trunk

    z = np.linspace(0.0, _LOG_LENGTH_M, 5)
    stem = _closed_trunk(z, np.full(5, _LOG_RADIUS_M), 10)
    # Lay it down along +x, centred, resting on the ground.
    v = np.asarray(stem.vertices)
    pts = np.column_stack([v[:, 2] - 0.5 * _LOG_LENGTH_M, v[:, 1], _LOG_RADIUS_M - v[:, 0]])
    n = np.asarray(stem.vertex_normals)
    normals = np.column_stack([n[:, 2], n[:, 1], -n[:, 0]])
    return trimesh.Trimesh(vertices=pts, faces=stem.faces, vertex_normals=normals, visual=stem.visual,
                           process=False, validate=False)


def _shrub() -> tuple[trimesh.Trimesh, trimesh.Trimesh]:
    from uasim.forestgen.trees import _envelope, _tubes, leaf_quads, uniform_in

    rng = np.random.default_rng(np.random.SeedSequence([0x5B, 0]))
    k = 5
    az = 2.0 * math.pi * (np.arange(k) + rng.uniform(0.0, 1.0, k)) / k
    tilt = np.radians(rng.uniform(10.0, 35.0, k))
    d = np.column_stack([np.sin(tilt) * np.cos(az), np.sin(tilt) * np.sin(az), np.cos(tilt)])
    stems, _, _ = _tubes(np.zeros((k, 3)), d, np.full(k, 1.1), np.full(k, 0.025), np.zeros(k), 2, 4)
    lo_z, hi_z = _SHRUB_CENTRE_M - _SHRUB_HALF_HEIGHT_M, _SHRUB_CENTRE_M + _SHRUB_HALF_HEIGHT_M
    inside, _, lo, hi = _envelope("spheroid", _SHRUB_RADIUS_M, lo_z, hi_z)
    count = int(round(_SHRUB_LAI * math.pi * _SHRUB_RADIUS_M**2 / _SHRUB_LEAF_SIDE_M**2))
    leaves = leaf_quads(rng, uniform_in(rng, inside, lo, hi, count), _SHRUB_LEAF_SIDE_M)
    return stems, leaves


@functools.lru_cache(maxsize=None)
def understory_meshes(kind: str) -> dict[str, trimesh.Trimesh]:
    """The prototype of ``kind`` as named parts: ``{"Stems", "Leaves"}`` (shrub), ``{"Log"}``, ``{"Rock"}``."""
    if kind == "shrub":
        stems, leaves = _shrub()
        return {"Stems": stems, "Leaves": leaves}
    if kind == "log":
        return {"Log": _log()}
    if kind == "rock":
        return {"Rock": _rock()}
    raise ValueError(f"unknown understory kind {kind!r}; choose one of: {', '.join(KINDS)}")

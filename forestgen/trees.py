"""Trees with structure: a trunk, branches of two orders and foliage as small quads, per species.

Branching follows the parametric model of J. Weber and J. Penn (1995), "Creation and rendering of
realistic trees", Proc. SIGGRAPH '95, 119-128, doi:10.1145/218380.218427 (the model behind Blender's
Sapling add-on and Arbaro), in a compact form written here:

- level-1 branches leave the stem at offsets spread over the crown, ``nBranches1`` of them, each turned
  ``nRotate`` about the stem from the last (phyllotaxis) and ``nDownAngle`` (+- its variation) away from
  it; their length is ``nLength1 * L_stem * ShapeRatio(shape, (L_stem - offset) / (L_stem - L_base))``
  with the paper's shape ratios (Sec. 4.3: conical, spherical, ..., tend flame);
- level-2 branches leave each level-1 branch, ``nBranches2`` times its length over the longest, length
  ``nLength2 * (L_parent - 0.6 offset)`` (the paper's rule for levels above 1), down angle and rotation
  about the parent; branches bend by ``nCurve`` degrees over their length (downward for conifers);
- radii: the stem's radius follows the species' trunk mesh; a child's base radius is
  ``r_parent (L_child / L_parent) ** ratio_power`` (the paper's ``RatioPower``), tapering to 20 %.

Foliage: quads of one size (``leaf_side_m``: 0.2 m at ``"leaves"`` detail, about a shoot or a few
leaves; 0.6 m at ``"clusters"``), centres uniform in the crown envelope (a cone for the conifer, a
spheroid for the broadleaf), normals uniform on the sphere: the spherical leaf angle distribution,
whose mean projection ratio is G = 0.5 (J. Ross 1981, "The radiation regime and architecture of plant
stands"). Scattered through the envelope, not hung on the twigs, the foliage is the turbid medium of
Beer-Lambert's law: the gap fraction along a path of length L through the crown is
``exp(-G LAD L)``, LAD = leaf area / envelope volume (tested). The total one-sided leaf area per tree is
the stand's leaf area index times the tree's crown projection area, ``LAI * pi R^2`` (the ground a
tree of a closed stand covers), with LAI from N. Breda (2003), "Ground-based measurements of leaf area
index: a review of methods, instruments and current controversies", J. Exp. Bot. 54:2403-2417, whose
compilation puts closed Norway spruce and European beech stands at LAI of about 4-9 (here 7 and 6).
Palm leaflets are cut from the species' frond surfaces (leaflet pairs along each rachis with gaps
between them); their area follows the frond geometry, not an LAI.
"""

from __future__ import annotations

import functools
import math
import zlib
from dataclasses import dataclass

import numpy as np
import trimesh

__all__ = ["BRANCHING", "LEAF_DETAILS", "PROTOTYPES_PER_SPECIES", "Branching", "TreeModel", "shape_ratio",
           "tree_model"]

LEAF_DETAILS = ("leaves", "clusters")
PROTOTYPES_PER_SPECIES = 3
_LEAF_SIDE_M = {"leaves": 0.2, "clusters": 0.6}
# Branch tubes per detail: (sides, segments along a level-1 branch, segments along a level-2 branch).
_TUBE_RES = {"leaves": (5, 4, 2), "clusters": (4, 3, 1)}
_TIP_RADIUS_FRACTION = 0.2
SHAPES = ("conical", "spherical", "hemispherical", "cylindrical", "tapered-cylindrical", "flame",
          "inverse-conical", "tend-flame")


def shape_ratio(shape: str, r: np.ndarray) -> np.ndarray:
    """Weber & Penn (1995) Sec. 4.3 shape ratio of ``r`` in [0, 1] (0 at the stem's top, 1 at the crown base)."""
    r = np.asarray(r, np.float64)
    return {
        "conical": lambda: 0.2 + 0.8 * r,
        "spherical": lambda: 0.2 + 0.8 * np.sin(math.pi * r),
        "hemispherical": lambda: 0.2 + 0.8 * np.sin(0.5 * math.pi * r),
        "cylindrical": lambda: np.ones_like(r),
        "tapered-cylindrical": lambda: 0.5 + 0.5 * r,
        "flame": lambda: np.where(r <= 0.7, r / 0.7, (1.0 - r) / 0.3),
        "inverse-conical": lambda: 1.0 - 0.8 * r,
        "tend-flame": lambda: np.where(r <= 0.7, 0.5 + 0.5 * r / 0.7, 0.5 + 0.5 * (1.0 - r) / 0.3),
    }[shape]()


@dataclass(frozen=True)
class Branching:
    """Weber-Penn parameters of a species (two branch levels) and its foliage.

    shape: one of :data:`SHAPES`; branches: (nBranches1, nBranches2); length: (nLength1, nLength2);
    down_angle_deg, down_angle_var_deg, rotate_deg, curve_deg: per level; ratio_power: RatioPower;
    stem_top: fraction of the height the branches reach up the stem; lai: the stand's one-sided leaf
    area index (m^2/m^2); envelope: ``"cone"``, ``"spheroid"`` or ``"fronds"``.
    """

    shape: str
    branches: tuple[int, int]
    length: tuple[float, float]
    down_angle_deg: tuple[float, float]
    down_angle_var_deg: tuple[float, float]
    rotate_deg: tuple[float, float]
    curve_deg: tuple[float, float]
    ratio_power: float
    stem_top: float
    lai: float
    envelope: str


BRANCHING: dict[str, Branching] = {
    # Norway spruce: whorled, near-horizontal drooping branches shortening to the top (conical).
    "conifer": Branching(shape="conical", branches=(60, 8), length=(0.16, 0.35), down_angle_deg=(80.0, 45.0),
                         down_angle_var_deg=(10.0, 10.0), rotate_deg=(137.5, 140.0), curve_deg=(-25.0, -10.0),
                         ratio_power=1.2, stem_top=0.97, lai=7.0, envelope="cone"),
    # Beech: fewer, longer ascending limbs filling a broad crown (tend flame), many side branches.
    "broadleaf": Branching(shape="tend-flame", branches=(24, 10), length=(0.30, 0.45), down_angle_deg=(50.0, 45.0),
                           down_angle_var_deg=(10.0, 15.0), rotate_deg=(137.5, 140.0), curve_deg=(10.0, -5.0),
                           ratio_power=1.4, stem_top=0.75, lai=6.0, envelope="spheroid"),
    # Coconut palm: no branches; the fronds carry the leaflets.
    "palm": Branching(shape="cylindrical", branches=(0, 0), length=(0.0, 0.0), down_angle_deg=(0.0, 0.0),
                      down_angle_var_deg=(0.0, 0.0), rotate_deg=(0.0, 0.0), curve_deg=(0.0, 0.0),
                      ratio_power=1.0, stem_top=1.0, lai=0.0, envelope="fronds"),
}


@dataclass(frozen=True)
class TreeModel:
    """One tree of a species at reference size: ``trunk``, ``branches`` and ``leaves`` trimesh meshes
    (vertex normals, UVs; base at the origin, +z up, metres), its one-sided leaf area (m^2), and the
    crown envelope's volume (m^3) the leaves fill (0 for palms)."""

    species: str
    index: int
    detail: str
    trunk: trimesh.Trimesh
    branches: trimesh.Trimesh
    leaves: trimesh.Trimesh
    leaf_area_m2: float
    envelope_volume_m3: float

    @property
    def triangle_count(self) -> int:
        """Triangles in trunk, branches and leaves together."""
        return len(self.trunk.faces) + len(self.branches.faces) + len(self.leaves.faces)


def _mesh(vertices, faces, normals, uv) -> trimesh.Trimesh:
    return trimesh.Trimesh(vertices=np.asarray(vertices, np.float64).reshape(-1, 3),
                           faces=np.asarray(faces, np.int64).reshape(-1, 3),
                           vertex_normals=np.asarray(normals, np.float64).reshape(-1, 3),
                           visual=trimesh.visual.TextureVisuals(uv=np.asarray(uv, np.float64).reshape(-1, 2)),
                           process=False, validate=False)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _perpendicular(d: np.ndarray) -> np.ndarray:
    """A unit vector perpendicular to each unit row of ``d`` (..., 3)."""
    ref = np.where(np.abs(d[..., 2:3]) < 0.9, [0.0, 0.0, 1.0], [1.0, 0.0, 0.0])
    return _unit(np.cross(d, ref))


def _rotate(v: np.ndarray, axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rodrigues: rotate rows ``v`` about unit rows ``axis`` by ``angle`` (rad), all broadcast."""
    c, s = np.cos(angle)[..., None], np.sin(angle)[..., None]
    return v * c + np.cross(axis, v) * s + axis * np.sum(axis * v, axis=-1, keepdims=True) * (1.0 - c)


def _tubes(start: np.ndarray, direction: np.ndarray, length: np.ndarray, radius: np.ndarray, bend_rad: np.ndarray,
           segments: int, sides: int) -> tuple[trimesh.Trimesh, np.ndarray, np.ndarray]:
    """Tapered tubes (B branches) bending in the vertical plane of their direction by ``bend_rad`` over
    their length. Returns the mesh and every branch's centreline (B, segments + 1, 3) and unit tangents."""
    b = len(start)
    t = np.linspace(0.0, 1.0, segments + 1)
    horiz = _unit(np.cross(direction, [0.0, 0.0, 1.0]) + 1e-12)  # bending axis: horizontal, across the branch
    angle = bend_rad[:, None] * t[None, :]  # (B, S+1): tangent turned progressively
    tangents = _rotate(np.repeat(direction[:, None, :], segments + 1, 1), horiz[:, None, :], -angle)
    ds = (length / segments)[:, None, None]
    steps = 0.5 * (tangents[:, 1:] + tangents[:, :-1]) * ds
    centre = start[:, None, :] + np.concatenate([np.zeros((b, 1, 3)), np.cumsum(steps, axis=1)], axis=1)
    r = radius[:, None] * (1.0 - (1.0 - _TIP_RADIUS_FRACTION) * t[None, :])
    e1 = _perpendicular(tangents)
    e2 = np.cross(tangents, e1)
    theta = np.linspace(0.0, 2.0 * math.pi, sides + 1)[:-1]
    ring = np.cos(theta)[None, None, :, None] * e1[:, :, None, :] + np.sin(theta)[None, None, :, None] * e2[:, :, None, :]
    verts = centre[:, :, None, :] + r[:, :, None, None] * ring  # (B, S+1, sides, 3)
    idx = np.arange((segments + 1) * sides).reshape(segments + 1, sides)
    a, bb = idx[:-1], np.roll(idx[:-1], -1, axis=1)
    c, d = np.roll(idx[1:], -1, axis=1), idx[1:]
    quad = np.concatenate([np.stack([a, bb, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    faces = quad[None, :, :] + (np.arange(b) * idx.size)[:, None, None]
    u = np.broadcast_to((np.arange(sides) / sides)[None, None, :], (b, segments + 1, sides))
    v = np.broadcast_to(t[None, :, None], (b, segments + 1, sides))
    uv = np.stack([u, v], -1)
    return _mesh(verts, faces, ring, uv), centre, tangents


def _empty() -> trimesh.Trimesh:
    return trimesh.Trimesh(vertices=np.zeros((0, 3)), faces=np.zeros((0, 3), np.int64), process=False, validate=False)


def _concat(meshes: list[trimesh.Trimesh]) -> trimesh.Trimesh:
    meshes = [m for m in meshes if len(m.faces)]
    if not meshes:
        return _empty()
    offsets = np.cumsum([0] + [len(m.vertices) for m in meshes])
    return _mesh(np.concatenate([m.vertices for m in meshes]),
                 np.concatenate([m.faces + o for m, o in zip(meshes, offsets)]),
                 np.concatenate([m.vertex_normals for m in meshes]),
                 np.concatenate([m.visual.uv for m in meshes]))


def leaf_quads(rng: np.random.Generator, centres_m: np.ndarray, side_m: float) -> trimesh.Trimesh:
    """Square leaves of side ``side_m`` at ``centres_m`` (N, 3), normals uniform on the sphere (the
    spherical leaf angle distribution) and a uniform random turn about the normal; UVs span each quad."""
    n = len(centres_m)
    normal = _unit(rng.standard_normal((n, 3)))
    e1 = _rotate(_perpendicular(normal), normal, rng.uniform(0.0, 2.0 * math.pi, n))
    e2 = np.cross(normal, e1)
    h = 0.5 * side_m
    corners = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], np.float64)
    verts = centres_m[:, None, :] + h * (corners[None, :, :1] * e1[:, None, :] + corners[None, :, 1:] * e2[:, None, :])
    faces = np.array([[0, 1, 2], [0, 2, 3]])[None, :, :] + 4 * np.arange(n)[:, None, None]
    uv = np.broadcast_to(0.5 * (corners + 1.0), (n, 4, 2))
    return _mesh(verts, faces, np.repeat(normal[:, None, :], 4, axis=1), uv)


def _envelope(kind: str, radius_m: float, base_m: float, top_m: float):
    """(inside(points) -> bool (N,), volume m^3, bounding box lo, hi) of a crown envelope."""
    length = top_m - base_m
    if kind == "cone":
        def inside(p):
            return (p[:, 2] >= base_m) & (np.hypot(p[:, 0], p[:, 1]) <= radius_m * (top_m - p[:, 2]) / length)
        volume = math.pi * radius_m**2 * length / 3.0
    else:  # spheroid, semi-axes (R, R, L / 2) about the crown's middle
        mid, half = 0.5 * (base_m + top_m), 0.5 * length

        def inside(p):
            return (p[:, 0] ** 2 + p[:, 1] ** 2) / radius_m**2 + ((p[:, 2] - mid) / half) ** 2 <= 1.0
        volume = 4.0 / 3.0 * math.pi * radius_m**2 * half
    return inside, volume, np.array([-radius_m, -radius_m, base_m]), np.array([radius_m, radius_m, top_m])


def uniform_in(rng: np.random.Generator, inside, lo: np.ndarray, hi: np.ndarray, n: int) -> np.ndarray:
    """``n`` points (n, 3) uniform in the region ``inside`` of the box [lo, hi] (batched rejection)."""
    out, have = np.empty((n, 3)), 0
    while have < n:
        p = lo + (hi - lo) * rng.random((2 * (n - have) + 16, 3))
        p = p[inside(p)][: n - have]
        out[have:have + len(p)] = p
        have += len(p)
    return out


def _branches(rng: np.random.Generator, prm: Branching, dims, sides: int, seg1: int, seg2: int) -> trimesh.Trimesh:
    """Level-1 branches on the stem and level-2 branches on them (Weber & Penn 1995, see the module docstring)."""
    h, cb = dims.height_m, dims.crown_base_m
    n1 = prm.branches[0]
    # Level 1: offsets from the crown base to stem_top, jittered; the longest reaches the crown radius.
    offset = cb + (prm.stem_top * h - cb) * (np.arange(n1) + rng.uniform(0.2, 0.8, n1)) / n1
    ratio = (h - offset) / (h - cb)
    length1 = prm.length[0] * h * shape_ratio(prm.shape, ratio)
    down = np.radians(prm.down_angle_deg[0] + prm.down_angle_var_deg[0] * rng.uniform(-1.0, 1.0, n1))
    azim = np.radians(prm.rotate_deg[0]) * np.arange(n1) + rng.uniform(-0.2, 0.2, n1)
    d1 = np.column_stack([np.sin(down) * np.cos(azim), np.sin(down) * np.sin(azim), np.cos(down)])
    # The horizontal reach (length x sin(down)) scaled so the longest branch ends at the crown radius.
    reach = length1 * np.sin(down)
    length1 *= dims.crown_radius_m / reach.max()
    stem_r = dims.trunk_radius_m * np.clip((h - offset) / (h - 1.3), 0.15, 1.0)
    r1 = 0.6 * stem_r * (length1 / length1.max()) ** prm.ratio_power
    start = np.column_stack([np.zeros((n1, 2)), offset])
    mesh1, centre1, tangent1 = _tubes(start, d1, length1, r1, np.radians(np.full(n1, prm.curve_deg[0])), seg1, sides)
    # Level 2: on each level-1 branch, count by its length, offsets over its outer 80 %.
    counts = np.maximum(1, np.round(prm.branches[1] * length1 / length1.max()).astype(int))
    parent = np.repeat(np.arange(n1), counts)
    n2 = len(parent)
    k = np.concatenate([np.arange(c) for c in counts])
    frac = 0.2 + 0.8 * (k + rng.uniform(0.2, 0.8, n2)) / counts[parent]
    seg_pos = frac * seg1
    i0 = np.minimum(np.floor(seg_pos).astype(int), seg1 - 1)
    w = (seg_pos - i0)[:, None]
    start2 = centre1[parent, i0] * (1 - w) + centre1[parent, i0 + 1] * w
    axis = _unit(tangent1[parent, i0] * (1 - w) + tangent1[parent, i0 + 1] * w)
    length2 = prm.length[1] * (length1[parent] - 0.6 * frac * length1[parent])
    down2 = np.radians(prm.down_angle_deg[1] + prm.down_angle_var_deg[1] * rng.uniform(-1.0, 1.0, n2))
    spin = np.radians(prm.rotate_deg[1]) * k + rng.uniform(-0.3, 0.3, n2)
    side = _rotate(_perpendicular(axis), axis, spin)
    d2 = _unit(np.cos(down2)[:, None] * axis + np.sin(down2)[:, None] * side)
    r2 = r1[parent] * (1.0 - 0.8 * frac) * (length2 / length1[parent]) ** prm.ratio_power
    mesh2, _, _ = _tubes(start2, d2, length2, r2, np.radians(np.full(n2, prm.curve_deg[1])), seg2, max(3, sides - 1))
    return _concat([mesh1, mesh2])


def _palm_leaflets(points: np.ndarray) -> trimesh.Trimesh:
    """Leaflets cut from the palm's frond surfaces (``points`` (F, S+1, 3, 3): per frond row the left
    edge, the rachis and the right edge): per frond segment a leaflet triangle each side from the
    rachis to the edge, half a segment wide at the rachis, so light passes between them."""
    rach0, rach1 = points[:, :-1, 1], points[:, 1:, 1]
    tris = []
    for edge in (0, 2):
        tip = 0.5 * (points[:, :-1, edge] + points[:, 1:, edge])
        tris.append(np.stack([rach0, 0.5 * (rach0 + rach1), tip], axis=2) if edge == 2
                    else np.stack([rach0, tip, 0.5 * (rach0 + rach1)], axis=2))
    verts = np.concatenate(tris, axis=1).reshape(-1, 3, 3)
    normal = _unit(np.cross(verts[:, 1] - verts[:, 0], verts[:, 2] - verts[:, 0]))
    normal = np.where(normal[:, 2:3] < 0, -normal, normal)  # face up (rendered double-sided)
    faces = np.arange(3 * len(verts)).reshape(-1, 3)
    uv = np.tile([[0.0, 0.0], [1.0, 0.5], [0.0, 1.0]], (len(verts), 1))
    return _mesh(verts.reshape(-1, 3), faces, np.repeat(normal, 3, axis=0), uv)


_PALM_LEAFLET_RES = {"leaves": (14, 40), "clusters": (10, 16)}  # (fronds, segments along a frond)


@functools.lru_cache(maxsize=None)
def tree_model(species_name: str, index: int, detail: str) -> TreeModel:
    """Prototype ``index`` (0 .. PROTOTYPES_PER_SPECIES - 1) of a species at ``detail`` (one of
    :data:`LEAF_DETAILS`), at the species' reference size; cached. Its random choices come from a
    Generator seeded by the species name and the index, so the same call gives the same tree; the
    ``leaves`` and ``clusters`` details of one index share the branch layout and the leaf area."""
    from uasim.config import check_choice, check_range
    from uasim.forestgen import species as sp

    check_choice("detail", detail, LEAF_DETAILS)
    check_range("index", index, 0, PROTOTYPES_PER_SPECIES - 1)
    s = sp.get_species(species_name)
    prm = BRANCHING[s.shape]
    dims = sp._Dims(s.ref_height_m, s.ref_trunk_radius_m, s.ref_crown_radius_m, s.ref_crown_base_m)
    seed = np.random.SeedSequence([zlib.crc32(species_name.encode()), int(index)])
    branch_rng, leaf_rng = (np.random.default_rng(c) for c in seed.spawn(2))
    shells = s.prototype("full")
    if prm.envelope == "fronds":
        fronds, segments = _PALM_LEAFLET_RES[detail]
        leaves = _palm_leaflets(sp.palm_frond_points(dims, fronds, segments, 3)[0])
        area = float(leaves.area)
        return TreeModel(species_name, index, detail, shells.trunk, _empty(), leaves, area, 0.0)
    sides, seg1, seg2 = _TUBE_RES[detail]
    branches = _branches(branch_rng, prm, dims, sides, seg1, seg2)
    inside, volume, lo, hi = _envelope(prm.envelope, dims.crown_radius_m, dims.crown_base_m, dims.height_m)
    area = prm.lai * math.pi * dims.crown_radius_m**2
    side = _LEAF_SIDE_M[detail]
    count = int(round(area / side**2))
    leaves = leaf_quads(leaf_rng, uniform_in(leaf_rng, inside, lo, hi, count), side)
    return TreeModel(species_name, index, detail, shells.trunk, branches, leaves, count * side**2, volume)

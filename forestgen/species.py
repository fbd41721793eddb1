"""Tree species: size allometry and procedural tree meshes (trunk and crown) for the forest scenes.

Each :class:`Species` has one *prototype* tree at a reference size (:class:`TreePrototype`): two
trimesh meshes, ``trunk`` and ``crown``, with per-vertex unit normals and UVs, in a full-detail and a
low-detail variant. Frame: tree base at the origin, ``+z`` up, metres. The USD PointInstancer places
every tree as that prototype scaled by ``(s_xy, s_xy, s_z)``, so per tree::

    height_m       = s_z  * ref_height_m          crown_radius_m = s_xy * ref_crown_radius_m
    crown_base_m   = s_z  * ref_crown_base_m      trunk_radius_m = s_xy * ref_trunk_radius_m

:meth:`Species.sample_sizes` draws ``(s_xy, s_z)``: a height from a truncated lognormal distribution,
then the diameter at breast height (DBH, 1.3 m) from a published height-diameter relation, inverted,
with multiplicative lognormal scatter. The crown radius follows the DBH proportionally; the ratio
``ref_crown_radius_m / ref_trunk_radius_m`` is a published crown-width-vs-DBH relation evaluated at
the reference DBH (a linearisation of that relation about the reference tree).

The prototype meshes honour the reference dimensions exactly: the trunk has a vertex ring at
z = 1.3 m whose vertices lie on ``ref_trunk_radius_m`` (the polygon's circumradius; its inradius is
``ref_trunk_radius_m * cos(pi / sides)``); the highest vertex of the tree is at ``ref_height_m``; the
crown's largest horizontal distance from the z axis is ``ref_crown_radius_m``; the lowest crown
vertex is at ``ref_crown_base_m``. Low detail keeps the same ``ref_*`` values (both are variants of
one USD prototype).

Where the numbers come from (each constant is also annotated where it is defined):

- Chave, J. et al. (2014), "Improved allometric models to estimate the aboveground biomass of
  tropical trees", Global Change Biology 20:3177-3190, doi:10.1111/gcb.12629, Eq. 6a:
  ln H = 0.893 - E + 0.760 ln D - 0.0340 (ln D)^2 (H in m, D in cm), residual standard error 0.243.
- Chrimes, D. & Lundqvist, L. (2004), "Simulated volume increment of managed uneven-aged Picea abies
  stands in central Sweden", manuscript, chapter I (p. 7) of D. Chrimes' PhD thesis, Swedish
  University of Agricultural Sciences: Naslund-type height curve for Norway spruce,
  H = 1.3 + (D / (2.044 + 0.204 D))^2.363 (D in cm), r^2 = 0.95, as transcribed in the R package
  github.com/Silviculturalist/forester (R/Chrimes_2004_mean_height_uneven_aged_Spruce.R). A thesis
  manuscript, not a journal paper.
- Hasenauer, H. (1997), "Dimensional relationships of open-grown trees in Austria", Forest Ecology
  and Management 96:197-206, doi:10.1016/S0378-1127(97)00057-1: crown diameter
  CD = exp(b0 + b1 ln D) (m, D in cm); Picea abies b0 = -0.3232, b1 = 0.6441; Fagus sylvatica
  b0 = 0.2662, b1 = 0.6072 (as transcribed in the R package Silviculturalist/Prognaus). Open-grown
  crowns are wider than crowns in closed stands.
- Palms (Arecaceae) have no secondary thickening: the stem reaches its diameter before it grows
  tall, so DBH is, to first order, independent of height (Tomlinson, P. B. (2006), "The uniqueness
  of palms", Botanical Journal of the Linnean Society 151:5-14). General descriptions of the coconut
  (Cocos nucifera) give a trunk of about 30-45 cm diameter, fronds 4-6 m long and a crown 6-9 m
  across; these are descriptive ranges, not a fitted allometry, and no single source was checked.
- Foliage albedo and 905 nm reflectance of the broadleaf species: the ASTER spectral library
  (Baldridge et al. 2009, Remote Sensing of Environment 113:711-715) JHU "deciduous" leaf-pile
  spectrum, as shipped with HELIOS++ (assets/spectra/deciduous.txt, Winiwarter et al. 2022, Remote
  Sensing of Environment 269:112772): 5.9 % at 450 nm, 10.9 % at 550 nm, 5.2 % at 650 nm and
  55.4 % at 900-920 nm. The other reflectances are estimates, marked as such below.
"""

from __future__ import annotations

import functools
import math
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np
import trimesh

from uasim.config import check_choice, check_positive, check_range
from uasim.errors import InputError

__all__ = [
    "BREAST_HEIGHT_M",
    "DETAILS",
    "SPECIES",
    "ChaveHeightDiameter",
    "ConstantDiameter",
    "FixedCrownRadius",
    "NaslundHeightDiameter",
    "PowerCrownDiameter",
    "Species",
    "TreePrototype",
    "get_species",
]

BREAST_HEIGHT_M = 1.3  # height of the DBH measurement (international forestry convention)
DETAILS: tuple[str, ...] = ("full", "low")
HEIGHT_TRUNCATION_SIGMA = 3.0  # heights and DBH scatter are drawn within +-3 standard deviations

_TWO_PI = 2.0 * math.pi
_DEGENERATE_AREA_M2 = 1e-10  # triangles smaller than this (collapsed grid rows at poles) are dropped


# --------------------------------------------------------------------------------------------------
# Allometry: height -> DBH, DBH -> crown radius
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class NaslundHeightDiameter:
    """Naslund-type height curve ``H = 1.3 + (D / (a + b D))**c`` (H in m, D in cm).

    Inverse: with ``y = (H - 1.3)**(1/c)``, ``D = a y / (1 - b y)``; defined for heights below the
    asymptote ``1.3 + b**-c``.
    """

    a: float
    b: float
    c: float

    def height_m(self, dbh_m: np.ndarray) -> np.ndarray:
        """Height in metres of trees with DBH ``dbh_m`` (metres)."""
        d_cm = 100.0 * np.asarray(dbh_m, dtype=np.float64)
        return BREAST_HEIGHT_M + (d_cm / (self.a + self.b * d_cm)) ** self.c

    def dbh_m(self, height_m: np.ndarray) -> np.ndarray:
        """DBH in metres predicted for heights ``height_m`` (metres); NaN at or above the asymptote."""
        h = np.asarray(height_m, dtype=np.float64)
        y = np.maximum(h - BREAST_HEIGHT_M, 0.0) ** (1.0 / self.c)
        den = 1.0 - self.b * y
        with np.errstate(divide="ignore", invalid="ignore"):
            d_cm = np.where(den > 0, self.a * y / den, np.nan)
        return d_cm / 100.0


@dataclass(frozen=True)
class ChaveHeightDiameter:
    """``ln H = a - E + b ln D - c (ln D)**2`` (H in m, D in cm): Chave et al. (2014) Eq. 6a form.

    Inverse: the smaller root of the quadratic in ``ln D``,
    ``ln D = (b - sqrt(b**2 - 4 c (ln H - a + E))) / (2 c)``.
    """

    a: float
    b: float
    c: float
    e: float = 0.0

    def height_m(self, dbh_m: np.ndarray) -> np.ndarray:
        """Height in metres of trees with DBH ``dbh_m`` (metres)."""
        ln_d = np.log(100.0 * np.asarray(dbh_m, dtype=np.float64))
        return np.exp(self.a - self.e + self.b * ln_d - self.c * ln_d**2)

    def dbh_m(self, height_m: np.ndarray) -> np.ndarray:
        """DBH in metres predicted for heights ``height_m`` (metres); NaN above the curve's maximum."""
        ln_h = np.log(np.asarray(height_m, dtype=np.float64))
        disc = self.b**2 - 4.0 * self.c * (ln_h - self.a + self.e)
        with np.errstate(invalid="ignore"):
            ln_d = (self.b - np.sqrt(disc)) / (2.0 * self.c)
        return np.exp(ln_d) / 100.0


@dataclass(frozen=True)
class ConstantDiameter:
    """DBH independent of height (palms: no secondary thickening), ``D = dbh_ref_m``."""

    dbh_ref_m: float

    def dbh_m(self, height_m: np.ndarray) -> np.ndarray:
        """DBH in metres for heights ``height_m`` (metres): the constant ``dbh_ref_m``."""
        return np.full(np.shape(height_m), self.dbh_ref_m, dtype=np.float64)


@dataclass(frozen=True)
class PowerCrownDiameter:
    """Crown diameter ``CD = exp(b0 + b1 ln D)`` (CD in m, D in cm), as in Hasenauer (1997)."""

    b0: float
    b1: float

    def crown_radius_m(self, dbh_m: float) -> float:
        """Crown radius in metres (half the crown diameter) for a DBH in metres."""
        return 0.5 * math.exp(self.b0 + self.b1 * math.log(100.0 * dbh_m))


@dataclass(frozen=True)
class FixedCrownRadius:
    """A crown radius that does not follow from DBH (palm crowns are set by frond length)."""

    radius_m: float

    def crown_radius_m(self, dbh_m: float) -> float:
        """Crown radius in metres (independent of ``dbh_m``)."""
        return self.radius_m


HeightDiameter = NaslundHeightDiameter | ChaveHeightDiameter | ConstantDiameter
CrownWidth = PowerCrownDiameter | FixedCrownRadius


# --------------------------------------------------------------------------------------------------
# Public types
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TreePrototype:
    """One species' tree at reference size, as two meshes (base at the origin, +z up, metres).

    ``trunk`` and ``crown`` are :class:`trimesh.Trimesh` with ``vertex_normals`` (unit length) and
    ``visual.uv`` (one ``(u, v)`` in [0, 1] per vertex: u around the circumference or across a
    frond, v along the height or along a frond). Closed parts (every trunk, the conifer and
    broadleaf crowns) wind counter-clockwise seen from outside; the palm crown is open ribbons and
    must be rendered double-sided (``crown_double_sided``). The meshes are shared by a cache: copy
    them before modifying.
    """

    species: str
    detail: str
    trunk: trimesh.Trimesh
    crown: trimesh.Trimesh
    crown_double_sided: bool
    ref_height_m: float
    ref_crown_radius_m: float
    ref_trunk_radius_m: float
    ref_crown_base_m: float

    @property
    def triangle_count(self) -> int:
        """Triangles in trunk and crown together."""
        return len(self.trunk.faces) + len(self.crown.faces)


@dataclass(frozen=True)
class Species:
    """A tree species: look, 905 nm reflectance, size distribution and allometry, mesh shape.

    Fields:
        name: the species key (``SPECIES[name]``).
        bark_color, foliage_color: linear RGB albedo, each component in [0, 1].
        bark_lidar_reflectance, foliage_lidar_reflectance: Lambertian reflectance at 905 nm, [0, 1].
        shape: which procedural mesh to build (``"conifer"``, ``"palm"`` or ``"broadleaf"``).
        height_median_m: median tree height (metres); also the prototype's reference height.
        height_cv: coefficient of variation of the (untruncated) lognormal height distribution,
            ``sqrt(exp(sigma**2) - 1)``; draws are truncated at +-3 sigma in log space.
        height_diameter: DBH predicted from height (an object with ``dbh_m(height_m)``).
        dbh_scatter_sigma: standard deviation of ln(DBH / predicted DBH) (truncated at +-3).
        crown_width: crown radius at the reference DBH (an object with ``crown_radius_m(dbh_m)``).
        crown_base_fraction: crown base height / tree height of the prototype.
    """

    name: str
    bark_color: tuple[float, float, float]
    foliage_color: tuple[float, float, float]
    bark_lidar_reflectance: float
    foliage_lidar_reflectance: float
    shape: Literal["conifer", "palm", "broadleaf"]
    height_median_m: float
    height_cv: float
    height_diameter: HeightDiameter
    dbh_scatter_sigma: float
    crown_width: CrownWidth
    crown_base_fraction: float

    def __post_init__(self) -> None:
        for field_name in ("bark_color", "foliage_color"):
            rgb = tuple(getattr(self, field_name))
            if len(rgb) != 3:
                raise InputError(f"{field_name} must have 3 components (linear RGB), got {rgb!r}")
            for k, value in enumerate(rgb):
                check_range(f"{field_name}[{k}]", value, 0.0, 1.0)
            object.__setattr__(self, field_name, tuple(float(c) for c in rgb))
        check_range("bark_lidar_reflectance", self.bark_lidar_reflectance, 0.0, 1.0)
        check_range("foliage_lidar_reflectance", self.foliage_lidar_reflectance, 0.0, 1.0)
        check_choice("shape", self.shape, _BUILDERS)
        check_positive("height_median_m", self.height_median_m)
        check_range("height_cv", self.height_cv, 0.0, 2.0, lo_open=True)
        check_range("dbh_scatter_sigma", self.dbh_scatter_sigma, 0.0, 1.0)
        check_range("crown_base_fraction", self.crown_base_fraction, 0.05, 0.95)
        lo_m, hi_m = self.height_range_m
        if lo_m <= 2.0 * BREAST_HEIGHT_M:
            raise InputError(
                f"height distribution of {self.name!r} reaches down to {lo_m:.2f} m; it must stay "
                f"above {2 * BREAST_HEIGHT_M} m (reduce height_cv or raise height_median_m)"
            )
        dbh = self.height_diameter.dbh_m(np.array([lo_m, self.height_median_m, hi_m]))
        if not np.all(np.isfinite(dbh) & (dbh > 0)):
            raise InputError(
                f"the height-diameter relation of {self.name!r} has no positive DBH over the height "
                f"range {lo_m:.2f}..{hi_m:.2f} m (above its asymptote?); lower height_median_m or height_cv"
            )

    # ---- reference size (the prototype at scale 1) -------------------------------------------------

    @property
    def height_sigma(self) -> float:
        """Standard deviation of ln(height), from the coefficient of variation."""
        return math.sqrt(math.log1p(self.height_cv**2))

    @property
    def height_range_m(self) -> tuple[float, float]:
        """(lowest, highest) height that :meth:`sample_sizes` can draw, metres."""
        k = HEIGHT_TRUNCATION_SIGMA * self.height_sigma
        return self.height_median_m * math.exp(-k), self.height_median_m * math.exp(k)

    @property
    def ref_height_m(self) -> float:
        """Height of the prototype, metres (the median height)."""
        return float(self.height_median_m)

    @property
    def ref_dbh_m(self) -> float:
        """DBH of the prototype, metres: the height-diameter relation at the reference height."""
        return float(self.height_diameter.dbh_m(np.array([self.ref_height_m]))[0])

    @property
    def ref_trunk_radius_m(self) -> float:
        """Trunk radius at breast height of the prototype, metres (DBH / 2)."""
        return 0.5 * self.ref_dbh_m

    @property
    def ref_crown_radius_m(self) -> float:
        """Crown radius of the prototype, metres (crown-width relation at the reference DBH)."""
        return float(self.crown_width.crown_radius_m(self.ref_dbh_m))

    @property
    def ref_crown_base_m(self) -> float:
        """Height of the lowest crown point of the prototype, metres."""
        return self.crown_base_fraction * self.ref_height_m

    # ---- sizes -----------------------------------------------------------------------------------

    def predicted_dbh_m(self, height_m: np.ndarray) -> np.ndarray:
        """DBH in metres that the species' height-diameter relation predicts for ``height_m``."""
        return np.asarray(self.height_diameter.dbh_m(np.asarray(height_m, dtype=np.float64)))

    def sample_sizes(self, rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
        """Draw ``n`` tree sizes as prototype scale factors ``(s_xy, s_z)``, each ``(n,)`` float64.

        Height ``H = height_median_m * exp(sigma_h z)`` with ``z`` standard normal truncated to
        +-3; ``DBH = predicted_dbh_m(H) * exp(dbh_scatter_sigma * e)``, ``e`` standard normal
        truncated to +-3. Returns ``s_xy = (DBH / 2) / ref_trunk_radius_m`` and
        ``s_z = H / ref_height_m``. All heights first, then all scatter terms, from ``rng``.
        """
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)):
            raise InputError(f"n must be an integer number of trees, got {n!r}")
        if n < 0:
            raise InputError(f"n must be >= 0, got {n}")
        z = _truncated_standard_normal(rng, int(n), HEIGHT_TRUNCATION_SIGMA)
        e = _truncated_standard_normal(rng, int(n), HEIGHT_TRUNCATION_SIGMA)
        height_m = self.height_median_m * np.exp(self.height_sigma * z)
        dbh_m = self.predicted_dbh_m(height_m) * np.exp(self.dbh_scatter_sigma * e)
        return 0.5 * dbh_m / self.ref_trunk_radius_m, height_m / self.ref_height_m

    # ---- meshes ----------------------------------------------------------------------------------

    def prototype(self, detail: str = "full") -> TreePrototype:
        """The species' tree at reference size, ``detail`` ``"full"`` or ``"low"`` (cached)."""
        check_choice("detail", detail, DETAILS)
        return _build_prototype(self, detail)


def _truncated_standard_normal(rng: np.random.Generator, n: int, limit: float) -> np.ndarray:
    """``n`` standard normal draws restricted to [-limit, limit] by redrawing the few outside."""
    z = rng.standard_normal(n)
    bad = np.abs(z) > limit
    while bad.any():  # one round per redraw of the rejected subset (0.27 % at 3 sigma)
        z[bad] = rng.standard_normal(int(bad.sum()))
        bad = np.abs(z) > limit
    return z


# --------------------------------------------------------------------------------------------------
# Mesh construction: parametric grids with a duplicated seam column, welded normals
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Patch:
    vertices: np.ndarray  # (N, 3)
    faces: np.ndarray  # (F, 3)
    uv: np.ndarray  # (N, 2)
    normals: np.ndarray  # (N, 3)


def _smooth_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted vertex normals, with vertices at the same position (seams, poles) welded."""
    _, weld = np.unique(np.round(vertices, 9) + 0.0, axis=0, return_inverse=True)
    weld = weld.ravel()  # (+ 0.0 turns -0.0 into 0.0)
    v0, v1, v2 = (vertices[faces[:, k]] for k in range(3))
    face_n = np.cross(v1 - v0, v2 - v0)  # length = 2 * area: area weighting
    acc = np.zeros((weld.max() + 1, 3))
    for k in range(3):
        np.add.at(acc, weld[faces[:, k]], face_n)
    n = acc[weld]
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def _grid_patch(points: np.ndarray, uv: np.ndarray) -> _Patch:
    """Triangulate an (R, C, 3) grid of points (rows along v, columns along u).

    Each cell (i, j) gives triangles (i,j)-(i,j+1)-(i+1,j+1) and (i,j)-(i+1,j+1)-(i+1,j): their
    normal is along d/du x d/dv. Triangles of collapsed rows (a pole or apex) are dropped and the
    vertices no face uses are removed.
    """
    rows, cols = points.shape[:2]
    idx = np.arange(rows * cols).reshape(rows, cols)
    a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, 1:], idx[1:, :-1]
    faces = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    verts = points.reshape(-1, 3)
    v0, v1, v2 = (verts[faces[:, k]] for k in range(3))
    area = 0.5 * np.linalg.norm(np.cross(v1 - v0, v2 - v0), axis=1)
    faces = faces[area > _DEGENERATE_AREA_M2]
    used, inverse = np.unique(faces, return_inverse=True)
    faces = inverse.reshape(-1, 3)
    verts = verts[used]
    return _Patch(verts, faces, uv.reshape(-1, 2)[used], _smooth_normals(verts, faces))


def _revolve(z_m: np.ndarray, r_m: np.ndarray, sides: int, v: np.ndarray) -> _Patch:
    """Surface of revolution about +z through profile points (z_m[i], r_m[i]), rows bottom to top.

    ``sides`` polygon vertices per ring lie on radius ``r_m[i]`` (u = j / sides around,
    counter-clockwise from +x seen from above; the seam column is duplicated). Rows ordered
    bottom-to-top give outward normals; rows ordered from the axis outward on a downward-facing
    disk give downward normals.
    """
    theta = np.linspace(0.0, _TWO_PI, sides + 1)
    theta[-1] = 0.0  # seam column: the same position as column 0, exactly
    cos_t, sin_t = np.cos(theta), np.sin(theta)
    z_grid = np.broadcast_to(z_m[:, None], (len(z_m), sides + 1))
    pts = np.stack([r_m[:, None] * cos_t[None, :], r_m[:, None] * sin_t[None, :], z_grid], axis=-1)
    u = np.linspace(0.0, 1.0, sides + 1)
    uv = np.stack(np.broadcast_arrays(u[None, :], v[:, None]), axis=-1)
    return _grid_patch(pts, uv)


def _to_trimesh(patches: list[_Patch]) -> trimesh.Trimesh:
    """Concatenate patches into one Trimesh carrying the vertex normals and UVs (not processed)."""
    offsets = np.cumsum([0] + [len(p.vertices) for p in patches])
    vertices = np.concatenate([p.vertices for p in patches])
    faces = np.concatenate([p.faces + off for p, off in zip(patches, offsets)])
    normals = np.concatenate([p.normals for p in patches])
    uv = np.clip(np.concatenate([p.uv for p in patches]), 0.0, 1.0)
    return trimesh.Trimesh(
        vertices=vertices,
        faces=faces,
        vertex_normals=normals,
        visual=trimesh.visual.TextureVisuals(uv=uv),
        process=False,
        validate=False,
    )


def _closed_trunk(z_m: np.ndarray, r_m: np.ndarray, sides: int) -> trimesh.Trimesh:
    """A capped trunk through rings (z_m, r_m), bottom to top; v = z / top height."""
    top = z_m[-1]
    side = _revolve(z_m, r_m, sides, z_m / top)
    bottom = _revolve(np.full(2, z_m[0]), np.array([0.0, r_m[0]]), sides, np.full(2, z_m[0] / top))
    cap = _revolve(np.full(2, top), np.array([r_m[-1], 0.0]), sides, np.ones(2))
    return _to_trimesh([side, bottom, cap])


def _trunk_rings(
    breast_radius_m: float, top_m: float, profile: Callable[[np.ndarray], np.ndarray], extra_rings: int
) -> tuple[np.ndarray, np.ndarray]:
    """Ring heights and radii: 0, optional flare rings, 1.3 m, ``extra_rings`` more up to ``top_m``.

    ``profile`` maps heights (m) to radius / breast_radius_m and must give exactly 1 at 1.3 m.
    """
    z = np.concatenate([[0.0, BREAST_HEIGHT_M], np.linspace(BREAST_HEIGHT_M, top_m, extra_rings + 2)[1:]])
    return z, breast_radius_m * profile(z)


@dataclass(frozen=True)
class _Dims:
    height_m: float
    trunk_radius_m: float
    crown_radius_m: float
    crown_base_m: float


def _fit_extents(vertices: np.ndarray, dims: _Dims) -> np.ndarray:
    """Scale x, y so the largest radial distance is the crown radius; map z affinely onto
    [crown base, height]."""
    out = vertices.copy()
    radial = np.hypot(out[:, 0], out[:, 1]).max()
    out[:, :2] *= dims.crown_radius_m / radial
    z0, z1 = out[:, 2].min(), out[:, 2].max()
    out[:, 2] = dims.crown_base_m + (out[:, 2] - z0) * (dims.height_m - dims.crown_base_m) / (z1 - z0)
    return out


# ---- conifer --------------------------------------------------------------------------------------

# Mesh resolution per detail: (trunk sides, trunk rings above 1.3 m, crown tiers, crown sides,
# rows per tier side, rows per tier underside).
_CONIFER_RES = {"full": (12, 3, 5, 20, 6, 3), "low": (6, 0, 1, 8, 2, 2)}
_CONIFER_TIER_SPREAD = 0.85  # tier rims spread over this fraction of the crown length
_CONIFER_DROOP_EXPONENT = 1.5  # tier profile r = R (1 - t**q): q > 1 bulges out, like drooping branches
_CONIFER_UNDERSIDE_RISE = 0.3  # tier underside rises this fraction of the tier height to the axis
_CONIFER_TRUNK_TOP = 0.92  # trunk ends at this fraction of the height, inside the top tier


def _conifer(dims: _Dims, detail: str) -> tuple[trimesh.Trimesh, trimesh.Trimesh, bool]:
    trunk_sides, extra, tiers, sides, side_rows, under_rows = _CONIFER_RES[detail]
    h, cb = dims.height_m, dims.crown_base_m
    # Trunk: a cone frustum on the cone that reaches r = 0 at the tree top, through r_bh at 1.3 m.
    z_t, r_t = _trunk_rings(
        dims.trunk_radius_m, _CONIFER_TRUNK_TOP * h, lambda z: (h - z) / (h - BREAST_HEIGHT_M), extra
    )
    trunk = _closed_trunk(z_t, r_t, trunk_sides)
    # Crown: stacked closed tiers; rims on the cone from (crown base, R) to (top, 0).
    length = h - cb
    bottoms = cb + length * _CONIFER_TIER_SPREAD * np.arange(tiers) / tiers
    tier_h = h - bottoms[-1]
    patches = []
    t = np.linspace(0.0, 1.0, side_rows)
    s = np.linspace(0.0, 1.0, under_rows)
    for z_b in bottoms:
        rim = dims.crown_radius_m * (h - z_b) / length
        z_side = z_b + tier_h * t
        r_side = rim * (1.0 - t**_CONIFER_DROOP_EXPONENT)
        patches.append(_revolve(z_side, r_side, sides, (z_side - cb) / length))
        z_under = z_b + _CONIFER_UNDERSIDE_RISE * tier_h * (1.0 - s)  # from the axis out to the rim
        patches.append(_revolve(z_under, rim * s, sides, (z_under - cb) / length))
    return trunk, _to_trimesh(patches), False


# ---- broadleaf ------------------------------------------------------------------------------------

# (trunk sides, trunk rings above 1.3 m, crown sides, crown latitude bands)
_BROADLEAF_RES = {"full": (12, 4, 40, 20), "low": (6, 0, 8, 5)}
_BROADLEAF_TRUNK_TOP = 0.4  # trunk reaches this fraction of the way from crown base to top
_BROADLEAF_TRUNK_TAPER = 0.6  # radius at the trunk top / radius at breast height
_BROADLEAF_LUMP_AMPLITUDE = 0.15  # largest relative radial displacement of the crown surface
_BROADLEAF_LUMP_TERMS = 9  # plane waves summed for the lumps
_BROADLEAF_LUMP_WAVENUMBER = (4.0, 7.0)  # rad per unit radius: a few lumps across the crown


def _lump_field(name: str, directions: np.ndarray) -> np.ndarray:
    """Smooth noise in [-1, 1] on unit ``directions``; fixed per species (seeded by its name)."""
    rng = np.random.default_rng(zlib.crc32(name.encode()))
    axes = rng.standard_normal((_BROADLEAF_LUMP_TERMS, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    k = rng.uniform(*_BROADLEAF_LUMP_WAVENUMBER, _BROADLEAF_LUMP_TERMS)
    phase = rng.uniform(0.0, _TWO_PI, _BROADLEAF_LUMP_TERMS)
    weight = rng.uniform(0.5, 1.0, _BROADLEAF_LUMP_TERMS)
    waves = np.sin(directions @ (axes * k[:, None]).T + phase)
    return waves @ weight / weight.sum()


def _broadleaf(dims: _Dims, detail: str, name: str) -> tuple[trimesh.Trimesh, trimesh.Trimesh, bool]:
    trunk_sides, extra, sides, bands = _BROADLEAF_RES[detail]
    h, cb = dims.height_m, dims.crown_base_m
    top = cb + _BROADLEAF_TRUNK_TOP * (h - cb)
    k = (1.0 - _BROADLEAF_TRUNK_TAPER) / (top - BREAST_HEIGHT_M)
    z_t, r_t = _trunk_rings(dims.trunk_radius_m, top, lambda z: 1.0 - k * (z - BREAST_HEIGHT_M), extra)
    trunk = _closed_trunk(z_t, r_t, trunk_sides)
    # Crown: a latitude-longitude ellipsoid, rows from the south pole up, displaced radially.
    polar = np.linspace(math.pi, 0.0, bands + 1)
    theta = np.linspace(0.0, _TWO_PI, sides + 1)
    theta[-1] = 0.0
    dirs = np.stack(
        [
            np.sin(polar)[:, None] * np.cos(theta)[None, :],
            np.sin(polar)[:, None] * np.sin(theta)[None, :],
            np.broadcast_to(np.cos(polar)[:, None], (bands + 1, sides + 1)),
        ],
        axis=-1,
    )
    dirs[0, :] = (0.0, 0.0, -1.0)  # exact poles, so their grid rows collapse to one point
    dirs[-1, :] = (0.0, 0.0, 1.0)
    rho = 1.0 + _BROADLEAF_LUMP_AMPLITUDE * _lump_field(name, dirs.reshape(-1, 3)).reshape(bands + 1, sides + 1)
    pts = dirs * rho[..., None] * np.array([1.0, 1.0, 0.5 * (h - cb) / dims.crown_radius_m])
    pts = _fit_extents(pts.reshape(-1, 3), dims).reshape(pts.shape)
    u = np.linspace(0.0, 1.0, sides + 1)
    v = (pts[..., 2] - cb) / (h - cb)
    crown = _to_trimesh([_grid_patch(pts, np.stack(np.broadcast_arrays(u[None, :], v), axis=-1))])
    return trunk, crown, False


# ---- palm -----------------------------------------------------------------------------------------

# (trunk sides, trunk rings above 1.3 m, fronds, segments along a frond, points across a frond)
_PALM_RES = {"full": (12, 6, 10, 12, 3), "low": (6, 0, 5, 4, 2)}
_PALM_GOLDEN_ANGLE = math.pi * (3.0 - math.sqrt(5.0))  # phyllotaxis: frond k at k * 137.5 deg
_PALM_ELEVATION_DEG = (55.0, 10.0)  # initial rachis elevation of the youngest .. oldest frond
_PALM_BEND_DEG = 100.0  # the rachis turns down by this much from base to tip
_PALM_BEND_EXPONENT = 1.6  # most of the bend near the tip (drooping)
_PALM_WIDTH = 0.25  # frond width / frond length (leaflets 0.5-1.5 m on a 4-6 m rachis)
_PALM_FOLD_DEG = 25.0  # the leaflet halves hang this far below the rachis (V section)
_PALM_BASE_FLARE = 1.3  # trunk radius at the ground / at breast height (swollen bole)
_PALM_TOP_TAPER = 0.8  # trunk radius at the crown / at breast height


def _palm_fronds(fronds: int, segments: int, across: int) -> tuple[np.ndarray, np.ndarray]:
    """Frond grids in frond-length units, bases at the origin: points (F, S+1, A, 3) and uv."""
    k = np.arange(fronds)
    azimuth = k * _PALM_GOLDEN_ANGLE
    elev0 = np.radians(np.linspace(*_PALM_ELEVATION_DEG, fronds))
    s = np.linspace(0.0, 1.0, segments + 1)
    elev = elev0[:, None] - np.radians(_PALM_BEND_DEG) * s[None, :] ** _PALM_BEND_EXPONENT
    # Rachis: integrate the unit tangent (cos elev, sin elev) over arc length (trapezoid rule).
    ds = np.diff(s)[None, :]

    def integrate(f: np.ndarray) -> np.ndarray:
        steps = np.cumsum(0.5 * (f[:, 1:] + f[:, :-1]) * ds, axis=1)
        return np.concatenate([np.zeros((fronds, 1)), steps], axis=1)

    horiz, up = integrate(np.cos(elev)), integrate(np.sin(elev))
    out_dir = np.stack([np.cos(azimuth), np.sin(azimuth), np.zeros(fronds)], axis=-1)  # (F, 3)
    left = np.stack([-np.sin(azimuth), np.cos(azimuth), np.zeros(fronds)], axis=-1)
    rachis = horiz[..., None] * out_dir[:, None, :] + up[..., None] * np.array([0.0, 0.0, 1.0])
    half_width = 0.5 * _PALM_WIDTH * (0.2 + 0.8 * np.sin(math.pi * s))  # narrow at base and tip
    across_pos = np.linspace(1.0, -1.0, across)  # +1 = left edge first: normals face up
    fold = math.radians(_PALM_FOLD_DEG) if across > 2 else 0.0
    offset = across_pos[None, None, :, None] * half_width[None, :, None, None] * math.cos(fold)
    lateral = offset * left[:, None, None, :]
    drop = np.abs(across_pos)[None, None, :] * half_width[None, :, None] * math.sin(fold)
    pts = rachis[:, :, None, :] + lateral
    pts[..., 2] -= drop
    u = np.linspace(0.0, 1.0, across)
    uv = np.stack(np.broadcast_arrays(u[None, None, :], s[None, :, None]), axis=-1)
    uv = np.broadcast_to(uv, (fronds, segments + 1, across, 2))
    return pts, uv


def palm_frond_points(dims: _Dims, fronds: int, segments: int, across: int):
    """The palm's fronds fitted to ``dims``: points (F, S+1, A, 3), uv, and the trunk top height (m)."""
    pts, uv = _palm_fronds(fronds, segments, across)
    flat = _fit_extents(pts.reshape(-1, 3), dims)
    # The frond bases (the origin before fitting) sit on the trunk top.
    z0, z1 = pts[..., 2].min(), pts[..., 2].max()
    top = dims.crown_base_m + (0.0 - z0) * (dims.height_m - dims.crown_base_m) / (z1 - z0)
    return flat.reshape(pts.shape), uv, top


def _palm(dims: _Dims, detail: str) -> tuple[trimesh.Trimesh, trimesh.Trimesh, bool]:
    trunk_sides, extra, fronds, segments, across = _PALM_RES[detail]
    pts, uv, top = palm_frond_points(dims, fronds, segments, across)
    crown = _to_trimesh([_grid_patch(pts[f], uv[f]) for f in range(fronds)])

    def profile(z: np.ndarray) -> np.ndarray:
        flare = 1.0 + (_PALM_BASE_FLARE - 1.0) * np.clip(1.0 - z / BREAST_HEIGHT_M, 0.0, 1.0) ** 2
        taper = 1.0 - (1.0 - _PALM_TOP_TAPER) * np.clip((z - BREAST_HEIGHT_M) / (top - BREAST_HEIGHT_M), 0.0, 1.0)
        return flare * taper

    z_t, r_t = _trunk_rings(dims.trunk_radius_m, top, profile, extra)
    if detail == "full":  # one flare ring between the ground and breast height
        z_t = np.insert(z_t, 1, 0.4 * BREAST_HEIGHT_M)
        r_t = dims.trunk_radius_m * profile(z_t)
    return _closed_trunk(z_t, r_t, trunk_sides), crown, True


_BUILDERS = {"conifer": _conifer, "palm": _palm, "broadleaf": _broadleaf}


@functools.lru_cache(maxsize=None)
def _build_prototype(species: Species, detail: str) -> TreePrototype:
    dims = _Dims(species.ref_height_m, species.ref_trunk_radius_m, species.ref_crown_radius_m, species.ref_crown_base_m)
    if species.shape == "broadleaf":
        trunk, crown, double_sided = _broadleaf(dims, detail, species.name)
    else:
        trunk, crown, double_sided = _BUILDERS[species.shape](dims, detail)
    return TreePrototype(
        species=species.name,
        detail=detail,
        trunk=trunk,
        crown=crown,
        crown_double_sided=double_sided,
        ref_height_m=dims.height_m,
        ref_crown_radius_m=dims.crown_radius_m,
        ref_trunk_radius_m=dims.trunk_radius_m,
        ref_crown_base_m=dims.crown_base_m,
    )


# --------------------------------------------------------------------------------------------------
# The species
# --------------------------------------------------------------------------------------------------

SPECIES: dict[str, Species] = {
    # Norway spruce (Picea abies), the paper's conifer forest (Fig. 2a-b).
    "conifer": Species(
        name="conifer",
        bark_color=(0.13, 0.09, 0.07),  # estimate: grey-brown spruce bark, linear RGB
        foliage_color=(0.035, 0.075, 0.035),  # estimate: darker than the deciduous spectrum below
        # Estimate, no spectrum checked: bark NIR reflectance is well below the leaf NIR plateau.
        bark_lidar_reflectance=0.35,
        # Estimate: about 0.75 x the deciduous 905 nm value (0.554); shoot clumping and thin
        # needles make conifer canopies darker in the NIR than broadleaf ones.
        foliage_lidar_reflectance=0.40,
        shape="conifer",
        # Modelling choice: a typical mature managed spruce. CV 0.15 keeps the +-3 sigma range
        # (14.0-34.6 m) below the height curve's 44 m asymptote.
        height_median_m=22.0,
        height_cv=0.15,
        # Chrimes & Lundqvist (2004), Naslund-type curve for Picea abies (see module docstring):
        # DBH 27.9 cm at 22 m.
        height_diameter=NaslundHeightDiameter(a=2.044, b=0.204, c=2.363),
        dbh_scatter_sigma=0.12,  # modelling choice: within-stand scatter of DBH at given height
        # Hasenauer (1997), Picea abies, open-grown: crown diameter 6.17 m at DBH 27.9 cm.
        crown_width=PowerCrownDiameter(b0=-0.3232, b1=0.6441),
        crown_base_fraction=0.35,  # modelling choice: live crown over the top 65 % of the stem
    ),
    # Coconut palm (Cocos nucifera), the paper's palm forest (Fig. 2c-d).
    "palm": Species(
        name="palm",
        bark_color=(0.20, 0.17, 0.13),  # estimate: grey-brown ringed stem
        foliage_color=(0.07, 0.13, 0.05),  # estimate: yellow-green fronds
        bark_lidar_reflectance=0.38,  # estimate, no spectrum checked
        foliage_lidar_reflectance=0.50,  # estimate: green-leaf NIR plateau, a little below 0.554
        shape="palm",
        # Modelling choice: tall coconut varieties reach 20-30 m; plantations are mostly 10-20 m.
        height_median_m=15.0,
        height_cv=0.22,  # +-3 sigma: 7.8-28.8 m
        # No secondary growth (Tomlinson 2006): DBH independent of height; 0.30 m is the low end
        # of the 30-45 cm coconut trunk diameter (above the swollen base).
        height_diameter=ConstantDiameter(dbh_ref_m=0.30),
        dbh_scatter_sigma=0.12,  # modelling choice: keeps 95 % of trunks within 24-38 cm
        # Fronds 4-6 m long, arching and drooping: crown 6-9 m across; radius 4 m.
        crown_width=FixedCrownRadius(radius_m=4.0),
        crown_base_fraction=0.76,  # frond tips droop 3.6 m below the top: matches the frond shape unscaled
    ),
    # A temperate broadleaf tree with a beech-like crown (Fagus sylvatica).
    "broadleaf": Species(
        name="broadleaf",
        bark_color=(0.25, 0.24, 0.22),  # estimate: smooth grey beech bark
        foliage_color=(0.052, 0.109, 0.059),  # ASTER JHU deciduous spectrum at 650/550/450 nm
        bark_lidar_reflectance=0.40,  # estimate, no spectrum checked
        foliage_lidar_reflectance=0.554,  # ASTER JHU deciduous spectrum, 900-920 nm
        shape="broadleaf",
        height_median_m=25.0,  # modelling choice: a mature beech
        height_cv=0.15,  # +-3 sigma: 16.0-39.2 m
        # Chave et al. (2014) Eq. 6a with E = 0. Calibrated on pantropical trees: used here, outside
        # its calibration region, as a generic angiosperm curve (the brief allows it). DBH 38.8 cm
        # at 25 m, typical of mature beech.
        height_diameter=ChaveHeightDiameter(a=0.893, b=0.760, c=0.0340, e=0.0),
        # Modelling choice. Chave's RSE 0.243 on ln H (about 0.48 on ln D) includes site-to-site
        # variation across 58 sites; within one stand the scatter is smaller.
        dbh_scatter_sigma=0.20,
        # Hasenauer (1997), Fagus sylvatica, open-grown: crown diameter 12.0 m at DBH 38.8 cm.
        crown_width=PowerCrownDiameter(b0=0.2662, b1=0.6072),
        crown_base_fraction=0.40,  # modelling choice: crown over the top 60 % of the height
    ),
}


def get_species(name: str) -> Species:
    """The :class:`Species` called ``name``; InputError listing the known names otherwise."""
    check_choice("species", name, sorted(SPECIES))
    return SPECIES[name]

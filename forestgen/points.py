"""Tree positions: planar point processes on a rectangle, in metres (ENU world, x east, y north).

Every generator takes an explicit :class:`numpy.random.Generator` ``rng``, a region
``bounds_m = (xmin_m, ymin_m, xmax_m, ymax_m)`` and an intensity ``density_per_m2`` (trees per square
metre), and returns an ``(N, 2)`` float64 array of tree base positions ``(x_m, y_m)``; a typed empty
``(0, 2)`` array when there are no trees. The same generator state gives the same array, in the same
order. All are vectorised: no Python loop per tree or per cell.

- :func:`cells`: the paper's method (Section III.A, eq. 1): independent Poisson counts per cell.
- :func:`poisson`: the exact homogeneous Poisson process.
- :func:`thomas`: the Thomas cluster process (clustered stands).
- :func:`matern_hardcore`: the Matern type II hard-core process (no two trunks closer than r).
- :func:`thin`: independent thinning by a density map (clearings, trails, inhomogeneous stands).
- :func:`generate_positions`: dispatch by process name (``PROCESSES``).

References used throughout:
    Chiu, Stoyan, Kendall & Mecke, *Stochastic Geometry and Its Applications*, 3rd ed., Wiley 2013,
    chapters 2 (Poisson process, thinning) and 5 (cluster and hard-core processes).
    Illian, Penttinen, Stoyan & Stoyan, *Statistical Analysis and Modelling of Spatial Point Patterns*,
    Wiley 2008, chapter 6 (Thomas and Matern hard-core processes).
    Thomas, "A generalization of Poisson's binomial limit for use in ecology", Biometrika 36, 1949.
    Matern, *Spatial Variation*, Meddelanden fran Statens Skogsforskningsinstitut 49(5), 1960.
    Clark & Evans, "Distance to nearest neighbor as a measure of spatial relationships in
    populations", Ecology 35(4), 1954 (mean nearest-neighbour distance 0.5/sqrt(lambda)).
    Lewis & Shedler, "Simulation of nonhomogeneous Poisson processes by thinning", Naval Research
    Logistics Quarterly 26(3), 1979.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from uasim.config import check_choice, check_finite, check_positive
from uasim.errors import InputError

__all__ = [
    "MAX_EXPECTED_POINTS",
    "PROCESSES",
    "cells",
    "generate_positions",
    "matern_hardcore",
    "poisson",
    "thin",
    "thomas",
]

PROCESSES: tuple[str, ...] = ("cells", "poisson", "thomas", "matern-hardcore")

# Guard against a typo (``--size 1e6 1e6 --density 1``) asking for 1e12 trees: the expected number of
# points a generator would draw (before any deletion) must not exceed this. 1e8 trees are 1.6 GB of
# float64 positions, far beyond the paper's 1e6-tree scale.
MAX_EXPECTED_POINTS = 100_000_000

# Cells per chunk when walking the non-empty cells of the `cells` process: bounds the working memory
# to a few tens of MB whatever the region size.
_CELL_CHUNK = 1 << 20

_EMPTY = np.empty((0, 2), dtype=np.float64)

Bounds = tuple[float, float, float, float]
DensityMap = Callable[[np.ndarray, np.ndarray], Any] | np.ndarray | str | os.PathLike


# ---------------------------------------------------------------------------------------------------
# validation helpers


def _check_rng(rng: Any) -> np.random.Generator:
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    return rng


def _check_bounds(bounds_m: Any) -> Bounds:
    """Return ``(xmin, ymin, xmax, ymax)`` as floats; raise InputError unless xmax > xmin and ymax > ymin."""
    try:
        values = tuple(bounds_m)
    except TypeError:
        raise InputError(f"bounds_m must be (xmin_m, ymin_m, xmax_m, ymax_m), got {bounds_m!r}") from None
    if len(values) != 4:
        raise InputError(f"bounds_m must have 4 values (xmin_m, ymin_m, xmax_m, ymax_m), got {len(values)}")
    names = ("xmin_m", "ymin_m", "xmax_m", "ymax_m")
    xmin, ymin, xmax, ymax = (check_finite(f"bounds_m {n}", v) for n, v in zip(names, values))
    if not xmax > xmin:
        raise InputError(f"bounds_m must have xmax_m > xmin_m, got xmin_m={xmin:g}, xmax_m={xmax:g}")
    if not ymax > ymin:
        raise InputError(f"bounds_m must have ymax_m > ymin_m, got ymin_m={ymin:g}, ymax_m={ymax:g}")
    return xmin, ymin, xmax, ymax


def _area_m2(b: Bounds) -> float:
    return (b[2] - b[0]) * (b[3] - b[1])


def _check_expected(expected: float, what: str) -> None:
    if expected > MAX_EXPECTED_POINTS:
        raise InputError(
            f"{what} would draw about {expected:.3g} points, more than the limit of {MAX_EXPECTED_POINTS:,}; "
            "reduce the region size or density_per_m2"
        )


def _uniform_in(rng: np.random.Generator, b: Bounds, n: int) -> np.ndarray:
    """``n`` points uniform in the rectangle ``b`` (metres), shape (n, 2)."""
    u = rng.random((n, 2))
    return np.column_stack((b[0] + u[:, 0] * (b[2] - b[0]), b[1] + u[:, 1] * (b[3] - b[1])))


def _inside(xy: np.ndarray, b: Bounds) -> np.ndarray:
    return (xy[:, 0] >= b[0]) & (xy[:, 0] <= b[2]) & (xy[:, 1] >= b[1]) & (xy[:, 1] <= b[3])


# ---------------------------------------------------------------------------------------------------
# the paper's cell method


def _zero_truncated_poisson(rng: np.random.Generator, mu: float, n: int) -> np.ndarray:
    """``n`` draws of K ~ Poisson(mu) conditioned on K >= 1, exactly and without rejection loops.

    A Poisson(mu) count is the number of arrivals of a unit-rate Poisson process on [0, mu]. Given at
    least one arrival, the first arrival time T has the exponential law truncated to [0, mu], and the
    arrivals after it form Poisson(mu - T) (strong Markov property). So K = 1 + Poisson(mu - T) with
    T = -log(1 - U (1 - exp(-mu))), U uniform.
    """
    u = rng.random(n)
    t = -np.log1p(-u * -math.expm1(-mu))
    return 1 + rng.poisson(np.maximum(mu - t, 0.0))


def _cell_block(
    rng: np.random.Generator,
    x0_m: float,
    y0_m: float,
    cell_w_m: float,
    cell_h_m: float,
    ncols: int,
    nrows: int,
    density_per_m2: float,
    progress: Callable[[float], object] | None = None,
) -> list[np.ndarray]:
    """Trees of a block of ``ncols x nrows`` equal cells, each with an independent Poisson count.

    Cells are numbered row-major; the indices of the non-empty cells are the partial sums of
    Geometric(p) gaps with p = P(K > 0) = 1 - exp(-lambda a), drawn a chunk at a time.
    ``progress(fraction)`` is called after each chunk with the fraction of the cells walked.
    """
    ncells = ncols * nrows
    if ncells == 0:
        return []
    mu = density_per_m2 * cell_w_m * cell_h_m
    p_nonempty = -math.expm1(-mu)
    expected = ncells * p_nonempty
    chunk = int(min(_CELL_CHUNK, expected + 6.0 * math.sqrt(expected) + 64))
    out: list[np.ndarray] = []
    last = -1  # index of the last non-empty cell found so far
    while True:
        gaps = rng.geometric(p_nonempty, size=chunk)
        # A gap larger than the cells left ends the walk; clipping keeps the sum far from int64 overflow.
        np.minimum(gaps, ncells + 1, out=gaps)
        idx = last + np.cumsum(gaps)
        done = idx[-1] >= ncells
        idx = idx[idx < ncells]
        if idx.size:
            counts = _zero_truncated_poisson(rng, mu, idx.size)
            cell = np.repeat(idx, counts)
            row, col = np.divmod(cell, ncols)
            u = rng.random((cell.size, 2))
            out.append(np.column_stack((x0_m + (col + u[:, 0]) * cell_w_m, y0_m + (row + u[:, 1]) * cell_h_m)))
            last = int(idx[-1])
        if progress is not None:
            progress(1.0 if done else (last + 1) / ncells)
        if done:
            return out


def cells(
    rng: np.random.Generator,
    bounds_m: Bounds,
    density_per_m2: float,
    *,
    cell_size_m: float = 0.5,
    progress: Callable[[float], object] | None = None,
) -> np.ndarray:
    """The paper's cell method (Section III.A, eq. 1): per-cell Poisson counts, uniform inside the cell.

    The region is split into square cells of side ``cell_size_m`` (metres, 0.5 m in the paper) from its
    south-west corner; the last column and row are clipped to the region, and each clipped cell uses
    its own area a: it independently gets k ~ Poisson(lambda a) trees, P(k) = (lambda a)^k e^(-lambda a)
    / k!, placed uniformly inside it. Since independent Poisson counts on disjoint cells sum to the
    Poisson process, this is an exact homogeneous Poisson process of intensity ``density_per_m2``
    (trees/m^2) for any cell size.

    Implementation, exact and scalable (a 10 km x 10 km region has 4e8 cells): the cells of equal area
    (the full cells, the clipped east column, the clipped north row, the clipped corner) are handled as
    separate blocks. In a block, which cells are non-empty is a sequence of independent Bernoulli(p)
    trials with p = 1 - exp(-lambda a), so the gaps between successive non-empty cell indices are
    i.i.d. Geometric(p); they are drawn in chunks of at most 2^20 so memory stays bounded. Each
    non-empty cell's count is then drawn from Poisson(lambda a) conditioned on k >= 1 (zero-truncated),
    which together is exactly independent per-cell Poisson draws, without touching the empty cells.

    Output order: block (full, east column, north row, corner), then cell (row-major), then tree.

    Args:
        rng: the random generator.
        bounds_m: (xmin_m, ymin_m, xmax_m, ymax_m) of the region, metres.
        density_per_m2: intensity lambda, trees per square metre, > 0.
        cell_size_m: cell side, metres, > 0.
        progress: called with the fraction of the region's cells walked, after each chunk.

    Returns:
        (N, 2) float64 tree positions, metres.
    """
    rng = _check_rng(rng)
    b = _check_bounds(bounds_m)
    lam = check_positive("density_per_m2", density_per_m2)
    size = check_positive("cell_size_m", cell_size_m)
    _check_expected(lam * _area_m2(b), "cells")
    width, height = b[2] - b[0], b[3] - b[1]
    # Full cells per axis; a remainder below 1e-9 of a cell is floating-point noise, not a clipped cell.
    nx = int(math.floor(width / size + 1e-9))
    ny = int(math.floor(height / size + 1e-9))
    rest_x = width - nx * size if width - nx * size > 1e-9 * size else 0.0
    rest_y = height - ny * size if height - ny * size > 1e-9 * size else 0.0
    if (nx + 1) * (ny + 1) > 2**62:
        raise InputError(f"cell_size_m = {cell_size_m!r} is too small for a {width:g} m x {height:g} m region")
    east_x0, north_y0 = b[0] + nx * size, b[1] + ny * size
    parts = _cell_block(rng, b[0], b[1], size, size, nx, ny, lam, progress)
    if rest_x:
        parts += _cell_block(rng, east_x0, b[1], rest_x, size, 1, ny, lam)
    if rest_y:
        parts += _cell_block(rng, b[0], north_y0, size, rest_y, nx, 1, lam)
    if rest_x and rest_y:
        parts += _cell_block(rng, east_x0, north_y0, rest_x, rest_y, 1, 1, lam)
    if not parts:
        return _EMPTY.copy()
    xy = np.concatenate(parts)
    # Keep round-off in (col + u) * size from stepping past the far edges.
    np.minimum(xy[:, 0], b[2], out=xy[:, 0])
    np.minimum(xy[:, 1], b[3], out=xy[:, 1])
    return xy


# ---------------------------------------------------------------------------------------------------
# exact Poisson, Thomas, Matern II


def poisson(rng: np.random.Generator, bounds_m: Bounds, density_per_m2: float) -> np.ndarray:
    """Exact homogeneous Poisson process: N ~ Poisson(lambda |A|) trees, each uniform in the region.

    Args:
        rng: the random generator.
        bounds_m: (xmin_m, ymin_m, xmax_m, ymax_m) of the region, metres.
        density_per_m2: intensity lambda, trees per square metre, > 0.

    Returns:
        (N, 2) float64 tree positions, metres.
    """
    rng = _check_rng(rng)
    b = _check_bounds(bounds_m)
    lam = check_positive("density_per_m2", density_per_m2)
    expected = lam * _area_m2(b)
    _check_expected(expected, "poisson")
    return _uniform_in(rng, b, int(rng.poisson(expected)))


def thomas(
    rng: np.random.Generator,
    bounds_m: Bounds,
    density_per_m2: float,
    *,
    children_per_parent: float = 8.0,
    cluster_sigma_m: float = 10.0,
) -> np.ndarray:
    """Thomas cluster process (Thomas 1949; Chiu et al. 2013, chapter 5) of overall intensity lambda.

    Parents form a Poisson process of intensity lambda / children_per_parent on the region enlarged by
    4 cluster_sigma_m on every side (edge correction: clusters whose parent lies just outside still
    reach in; the kernel mass beyond 4 sigma is 3e-5 per axis). Each parent has Poisson(
    children_per_parent) children displaced by isotropic Gaussian offsets of standard deviation
    ``cluster_sigma_m``; children outside the region are dropped. Parents are not trees.

    The count in a W x H region has mean lambda W H and variance
    lambda W H + lambda children_per_parent I(W) I(H), with
    I(L) = L (2 Phi(L/s) - 1) - 2 s^2 (phi_s(0) - phi_s(L)), s = sqrt(2) sigma (overdispersed).

    Args:
        rng: the random generator.
        bounds_m: (xmin_m, ymin_m, xmax_m, ymax_m) of the region, metres.
        density_per_m2: overall intensity lambda, trees per square metre, > 0.
        children_per_parent: mean number of trees per cluster, > 0.
        cluster_sigma_m: standard deviation of a tree's offset from its cluster centre, metres, > 0.

    Returns:
        (N, 2) float64 tree positions, metres; ordered by cluster.
    """
    rng = _check_rng(rng)
    b = _check_bounds(bounds_m)
    lam = check_positive("density_per_m2", density_per_m2)
    mean_children = check_positive("children_per_parent", children_per_parent)
    sigma = check_positive("cluster_sigma_m", cluster_sigma_m)
    pad = 4.0 * sigma
    ext = (b[0] - pad, b[1] - pad, b[2] + pad, b[3] + pad)
    expected_parents = lam / mean_children * _area_m2(ext)
    _check_expected(expected_parents * (1.0 + mean_children), "thomas")
    parents = _uniform_in(rng, ext, int(rng.poisson(expected_parents)))
    n_children = rng.poisson(mean_children, size=len(parents))
    children = np.repeat(parents, n_children, axis=0) + rng.normal(0.0, sigma, size=(int(n_children.sum()), 2))
    return np.ascontiguousarray(children[_inside(children, b)])


def _matern_parent_intensity(density_per_m2: float, min_distance_m: float) -> float:
    """Parent intensity lambda_p of a Matern II process that retains ``density_per_m2`` (per m^2).

    The retained intensity is (1 - exp(-lambda_p pi r^2)) / (pi r^2) (Matern 1960; Illian et al. 2008,
    chapter 6), so lambda_p = -ln(1 - lambda pi r^2) / (pi r^2), defined for lambda pi r^2 < 1.
    """
    disc_m2 = math.pi * min_distance_m**2
    fill = density_per_m2 * disc_m2
    if fill >= 1.0:
        raise InputError(
            f"density_per_m2 = {density_per_m2:g} is too high for min_distance_m = {min_distance_m:g}: "
            f"the Matern II hard-core process needs density_per_m2 < 1/(pi min_distance_m^2) = {1.0 / disc_m2:.6g}"
        )
    return -math.log1p(-fill) / disc_m2


def matern_hardcore(
    rng: np.random.Generator,
    bounds_m: Bounds,
    density_per_m2: float,
    *,
    min_distance_m: float = 2.0,
) -> np.ndarray:
    """Matern type II hard-core process with final intensity lambda: no two trunks closer than r.

    Parents form a Poisson process of intensity lambda_p = -ln(1 - lambda pi r^2) / (pi r^2) on the
    region enlarged by r (edge correction: a parent just outside can still delete one inside), each with
    a uniform mark; a parent is deleted if another parent within r has a smaller mark. The survivors
    inside the region are the trees; their intensity is (1 - exp(-lambda_p pi r^2)) / (pi r^2) = lambda
    (Matern 1960; Illian et al. 2008, chapter 6). Requires lambda pi r^2 < 1.

    Args:
        rng: the random generator.
        bounds_m: (xmin_m, ymin_m, xmax_m, ymax_m) of the region, metres.
        density_per_m2: final intensity lambda, trees per square metre, > 0 and < 1/(pi r^2).
        min_distance_m: hard-core distance r, metres, > 0.

    Returns:
        (N, 2) float64 tree positions, metres; every pair more than ``min_distance_m`` apart.
    """
    from scipy.spatial import cKDTree

    rng = _check_rng(rng)
    b = _check_bounds(bounds_m)
    lam = check_positive("density_per_m2", density_per_m2)
    r = check_positive("min_distance_m", min_distance_m)
    lam_parent = _matern_parent_intensity(lam, r)
    ext = (b[0] - r, b[1] - r, b[2] + r, b[3] + r)
    expected = lam_parent * _area_m2(ext)
    _check_expected(expected, "matern-hardcore")
    parents = _uniform_in(rng, ext, int(rng.poisson(expected)))
    marks = rng.random(len(parents))
    keep = np.ones(len(parents), dtype=bool)
    if len(parents) > 1:
        pairs = cKDTree(parents).query_pairs(r, output_type="ndarray")
        if len(pairs):
            i, j = pairs[:, 0], pairs[:, 1]
            keep[np.where(marks[i] > marks[j], i, j)] = False
    keep &= _inside(parents, b)
    return np.ascontiguousarray(parents[keep])


# ---------------------------------------------------------------------------------------------------
# inhomogeneous forests by thinning


def _read_density_image(path: str | os.PathLike) -> np.ndarray:
    """Read a grayscale image as an array; a missing or undecodable file raises InputError naming it."""
    import cv2

    path = Path(path)
    if not path.is_file():
        raise InputError(f"density_map image {str(path)!r} does not exist")
    try:
        data = np.fromfile(path, dtype=np.uint8)
    except OSError as exc:
        raise InputError(f"density_map image {str(path)!r} is not readable: {exc}") from None
    # imdecode with IMREAD_UNCHANGED is cv2.imread(path, IMREAD_UNCHANGED) on the bytes: it keeps 16-bit
    # depth, reads non-ASCII paths and prints no warning for a corrupt file.
    image = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
    if image is None:
        raise InputError(
            f"density_map image {str(path)!r} is not a readable image (corrupt or unsupported format)"
        )
    if image.ndim == 3:
        if image.shape[2] in (3, 4) and np.all(image[:, :, :3] == image[:, :, :1]):
            image = image[:, :, 0]  # a gray picture saved as RGB(A)
        else:
            raise InputError(
                f"density_map image {str(path)!r} must be grayscale, got {image.shape[2]} colour channels"
            )
    return image


def _normalise_map(image: np.ndarray, what: str) -> np.ndarray:
    """Scale an image to 0..1: unsigned integers by their dtype's max, floats and bools as they are."""
    image = np.asarray(image)
    if image.ndim != 2 or image.size == 0:
        raise InputError(f"{what} must be a non-empty 2-D array, got shape {image.shape}")
    if image.dtype == bool:
        return image.astype(np.float64)
    if np.issubdtype(image.dtype, np.unsignedinteger):
        return image.astype(np.float64) / np.iinfo(image.dtype).max
    if not (np.issubdtype(image.dtype, np.floating) or np.issubdtype(image.dtype, np.signedinteger)):
        raise InputError(f"{what} must hold numbers, got dtype {image.dtype}")
    values = image.astype(np.float64)
    lo, hi = float(np.min(values)), float(np.max(values))
    if not (np.isfinite(lo) and np.isfinite(hi)) or lo < 0.0 or hi > 1.0:
        raise InputError(
            f"{what} values must lie in 0..1 (unsigned-integer images are scaled by their dtype's max), "
            f"got min {lo:g}, max {hi:g}"
        )
    return values


def thin(
    rng: np.random.Generator,
    xy_m: np.ndarray,
    density_map: DensityMap,
    bounds_m: Bounds,
    *,
    density_per_m2: float,
) -> np.ndarray:
    """Independent thinning to an inhomogeneous intensity lambda(x, y) <= density_per_m2.

    ``xy_m`` is a pattern generated at intensity ``density_per_m2``; each point is kept independently
    with probability lambda(x, y) / density_per_m2 (Lewis & Shedler 1979). Thinning a Poisson process
    this way gives the inhomogeneous Poisson process of intensity lambda(x, y); thinning a clustered or
    hard-core pattern keeps its structure locally.

    ``density_map`` is one of:
        - a callable ``lambda(x_m, y_m) -> trees/m^2``, vectorised over arrays; values must lie in
          0..density_per_m2;
        - a 2-D array, or the path of a grayscale image (8- or 16-bit, scaled to 0..1 by the dtype's
          max; float arrays must already lie in 0..1), covering ``bounds_m`` with row 0 at the north
          edge (ymax) and column 0 at the west edge (xmin), as an image shown as a map; it is sampled
          at the nearest pixel, and a value v means intensity v * density_per_m2.

    Args:
        rng: the random generator.
        xy_m: (N, 2) positions, metres, inside ``bounds_m`` when the map is an image or array.
        density_map: see above.
        bounds_m: (xmin_m, ymin_m, xmax_m, ymax_m) that the image covers, metres.
        density_per_m2: the intensity the pattern was generated at (trees/m^2), > 0.

    Returns:
        (M, 2) float64 kept positions, metres, in their original order.
    """
    rng = _check_rng(rng)
    b = _check_bounds(bounds_m)
    lam = check_positive("density_per_m2", density_per_m2)
    xy = np.asarray(xy_m, dtype=np.float64)
    if xy.ndim != 2 or xy.shape[1] != 2:
        raise InputError(f"xy_m must have shape (N, 2), got {xy.shape}")
    if not np.all(np.isfinite(xy)):
        raise InputError("xy_m must be finite")
    if callable(density_map):
        values = np.asarray(density_map(xy[:, 0].copy(), xy[:, 1].copy()), dtype=np.float64)
        try:
            values = np.broadcast_to(values, (len(xy),))
        except ValueError:
            raise InputError(
                f"density_map callable must return one value per point ({len(xy)}), got shape {values.shape}"
            ) from None
        if values.size:
            lo, hi = float(np.min(values)), float(np.max(values))
            if not (np.isfinite(lo) and np.isfinite(hi)):
                raise InputError("density_map callable returned a non-finite density")
            if hi > lam * (1.0 + 1e-12):
                raise InputError(
                    f"density_map callable returned a density up to {hi:g} trees/m^2, above "
                    f"density_per_m2 = {lam:g} (the thinning needs 0 <= lambda(x, y) <= density_per_m2)"
                )
            if lo < 0.0:
                raise InputError(f"density_map callable returned a negative density, min {lo:g} trees/m^2")
        keep_p = values / lam
    else:
        if isinstance(density_map, (str, os.PathLike)):
            image = _normalise_map(_read_density_image(density_map), f"density_map image {str(density_map)!r}")
        elif isinstance(density_map, np.ndarray):
            image = _normalise_map(density_map, "density_map array")
        else:
            raise InputError(
                "density_map must be a callable lambda(x_m, y_m), a 2-D array or an image path, "
                f"got {type(density_map).__name__}"
            )
        if len(xy) and not np.all(_inside(xy, b)):
            raise InputError("xy_m has points outside bounds_m, which the density_map image must cover")
        rows, cols = image.shape
        col = np.floor((xy[:, 0] - b[0]) / (b[2] - b[0]) * cols).astype(np.int64)
        row = np.floor((b[3] - xy[:, 1]) / (b[3] - b[1]) * rows).astype(np.int64)
        keep_p = image[np.clip(row, 0, rows - 1), np.clip(col, 0, cols - 1)]
    keep = rng.random(len(xy)) < keep_p
    return np.ascontiguousarray(xy[keep]) if len(xy) else _EMPTY.copy()


# ---------------------------------------------------------------------------------------------------
# dispatch

_PARAMS: dict[str, tuple[str, ...]] = {
    "cells": ("cell_size_m",),
    "poisson": (),
    "thomas": ("children_per_parent", "cluster_sigma_m"),
    "matern-hardcore": ("min_distance_m",),
}

_FUNCTIONS: dict[str, Callable[..., np.ndarray]] = {
    "cells": cells,
    "poisson": poisson,
    "thomas": thomas,
    "matern-hardcore": matern_hardcore,
}


def generate_positions(
    rng: np.random.Generator,
    process: str,
    bounds_m: Bounds,
    density_per_m2: float,
    *,
    density_map: DensityMap | None = None,
    progress: Callable[[float], object] | None = None,
    **params: Any,
) -> np.ndarray:
    """Tree positions (N, 2), metres, from the point process named ``process`` (one of ``PROCESSES``).

    ``params`` are that process's keyword parameters (``cell_size_m``; ``children_per_parent``,
    ``cluster_sigma_m``; ``min_distance_m``). With a ``density_map`` the pattern is generated at
    ``density_per_m2`` and then thinned by :func:`thin`. ``progress(fraction)`` is called as the
    pattern is drawn (the cells process, chunk by chunk) and with 1.0 once it is.
    """
    check_choice("process", process, PROCESSES)
    allowed = _PARAMS[process]
    for name in sorted(params):
        if name not in allowed:
            raise InputError(
                f"unknown parameter {name!r} for process {process!r}; "
                f"allowed: {', '.join(allowed) if allowed else 'none'}"
            )
    if process == "cells":  # the one process that walks the region in chunks
        params["progress"] = progress
    xy = _FUNCTIONS[process](rng, bounds_m, density_per_m2, **params)
    if density_map is not None:
        xy = thin(rng, xy, density_map, bounds_m, density_per_m2=density_per_m2)
    if progress is not None:
        progress(1.0)
    return xy

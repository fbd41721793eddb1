"""Point processes against theory: Poisson counts, uniformity, hard-core distance, clustering.

Every statistical assertion is a test at significance ALPHA against a distribution derived from
theory (not from earlier output of this code). The seeds are fixed, so the tests are deterministic;
ALPHA is the chance that a correct implementation would fail one assertion for a random choice of seeds.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from scipy import stats
from scipy.spatial import cKDTree

from uasim.forestgen import points as P
from uasim.errors import InputError

ALPHA = 1e-4
Z = stats.norm.isf(ALPHA / 2)  # two-sided z bound for ALPHA, about 3.89


def gen(seed: int) -> np.random.Generator:
    return np.random.default_rng(seed)


def counts_over_seeds(fn, n_seeds: int = 400, start: int = 0) -> np.ndarray:
    return np.array([len(fn(gen(s))) for s in range(start, start + n_seeds)])


def assert_poisson_counts(counts: np.ndarray, mu: float) -> None:
    """Counts look like i.i.d. Poisson(mu): mean z-test with the known mean, and the index-of-dispersion
    test, sum (N - mean)^2 / mean ~ chi2(n - 1) under the Poisson law (Fisher 1950)."""
    n = len(counts)
    z = (counts.mean() - mu) / math.sqrt(mu / n)
    assert abs(z) < Z, f"mean {counts.mean():.4g} vs Poisson mean {mu:.4g} (z = {z:.2f})"
    d = np.sum((counts - counts.mean()) ** 2) / counts.mean()
    p = 2 * min(stats.chi2.sf(d, n - 1), stats.chi2.cdf(d, n - 1))
    assert p > ALPHA, f"variance {counts.var(ddof=1):.4g} vs Poisson {mu:.4g} (dispersion p = {p:.2g})"


def assert_uniform_quadrats(xy: np.ndarray, bounds, nx: int, ny: int) -> None:
    """Given N, a uniform pattern has multinomial quadrat counts: Pearson chi2 with nx ny - 1 dof."""
    xmin, ymin, xmax, ymax = bounds
    hist, _, _ = np.histogram2d(xy[:, 0], xy[:, 1], bins=(nx, ny), range=((xmin, xmax), (ymin, ymax)))
    expected = len(xy) / (nx * ny)
    chi2 = np.sum((hist - expected) ** 2) / expected
    p = stats.chi2.sf(chi2, nx * ny - 1)
    assert p > ALPHA, f"quadrat chi2 = {chi2:.1f} on {nx * ny - 1} dof, p = {p:.2g}"


def in_box(xy: np.ndarray, box) -> np.ndarray:
    return (xy[:, 0] >= box[0]) & (xy[:, 0] < box[2]) & (xy[:, 1] >= box[1]) & (xy[:, 1] < box[3])


def gauss_self_overlap_1d(length_m: float, s_m: float) -> float:
    """I(L) = int_0^L int_0^L phi_s(x - y) dx dy for a centred normal density of std s (closed form)."""
    phi = lambda u: math.exp(-0.5 * (u / s_m) ** 2) / (s_m * math.sqrt(2 * math.pi))  # noqa: E731
    return length_m * (2 * stats.norm.cdf(length_m / s_m) - 1) - 2 * s_m**2 * (phi(0.0) - phi(length_m))


# --------------------------------------------------------------------------------------------------
# counts against Poisson(lambda |A|)


@pytest.mark.parametrize(
    ("fn", "area_m2"),
    [
        (lambda r: P.cells(r, (0.0, 0.0, 10.3, 7.7), 0.2), 10.3 * 7.7),  # clipped last column and row
        (lambda r: P.cells(r, (-3.0, 5.0, 7.0, 13.0), 0.2, cell_size_m=2.0), 80.0),  # aligned 2 m cells
        (lambda r: P.poisson(r, (0.0, 0.0, 10.3, 7.7), 0.2), 10.3 * 7.7),
    ],
    ids=["cells-clipped", "cells-2m", "poisson"],
)
def test_counts_are_poisson(fn, area_m2):
    assert_poisson_counts(counts_over_seeds(fn), 0.2 * area_m2)


@pytest.mark.parametrize(("cell_size_m", "density_per_m2"), [(0.5, 1.0), (1.0, 1.5), (4.0, 1.0)])
def test_cells_per_cell_counts_follow_eq1(cell_size_m, density_per_m2):
    """The paper's eq. 1: each cell's count is Poisson(lambda a), small mu (mostly empty) to large."""
    side_m = 20 * cell_size_m
    mu = density_per_m2 * cell_size_m**2
    per_cell = []
    for seed in range(30):
        xy = P.cells(gen(seed), (0.0, 0.0, side_m, side_m), density_per_m2, cell_size_m=cell_size_m)
        idx = np.floor(xy / cell_size_m).astype(int).clip(0, 19)
        per_cell.append(np.bincount(idx[:, 1] * 20 + idx[:, 0], minlength=400))
    k = np.concatenate(per_cell)
    # Pearson chi2 of the count histogram against the Poisson pmf, bins with expectation >= 5 (tail pooled).
    kmax = int(stats.poisson.isf(5.0 / k.size, mu))
    observed = np.bincount(np.minimum(k, kmax + 1), minlength=kmax + 2)[: kmax + 2].astype(float)
    pmf = stats.poisson.pmf(np.arange(kmax + 1), mu)
    expected = k.size * np.append(pmf, 1.0 - pmf.sum())
    lo = int(stats.poisson.ppf(5.0 / k.size, mu))  # pool the sparse low tail too (large mu)
    observed = np.concatenate(([observed[: lo + 1].sum()], observed[lo + 1 :]))
    expected = np.concatenate(([expected[: lo + 1].sum()], expected[lo + 1 :]))
    chi2 = np.sum((observed - expected) ** 2 / expected)
    p = stats.chi2.sf(chi2, len(observed) - 1)
    assert p > ALPHA, f"per-cell counts vs Poisson({mu}): chi2 {chi2:.1f}, p = {p:.2g}"


def test_cells_clipped_edge_cells_unbiased():
    """Region 5 m x 3 m with 2 m cells: 2 x 1 full cells, a 1 m east column, a 1 m north row, a corner."""
    bounds, lam = (0.0, 0.0, 5.0, 3.0), 0.5
    boxes = {"full": (0, 0, 4, 2), "east": (4, 0, 5.1, 2), "north": (0, 2, 4, 3.1), "corner": (4, 2, 5.1, 3.1)}
    areas = {"full": 8.0, "east": 2.0, "north": 4.0, "corner": 1.0}
    samples = [P.cells(gen(s), bounds, lam, cell_size_m=2.0) for s in range(400)]
    for name, box in boxes.items():
        counts = np.array([in_box(xy, box).sum() for xy in samples])
        assert_poisson_counts(counts, lam * areas[name])


def test_cells_region_smaller_than_one_cell():
    bounds = (1.0, 2.0, 1.3, 2.2)  # 0.3 m x 0.2 m, default 0.5 m cells: one clipped corner cell
    samples = [P.cells(gen(s), bounds, 50.0) for s in range(400)]
    assert_poisson_counts(np.array([len(xy) for xy in samples]), 50.0 * 0.06)
    xy = np.concatenate(samples)
    assert np.all((xy >= [1.0, 2.0]) & (xy <= [1.3, 2.2]))


def test_cells_floating_point_multiple_is_not_a_sliver():
    """0.3 m / 0.1 m is 2.9999999999999996 in floating point: three full cells, not two and a sliver."""
    xy = np.concatenate([P.cells(gen(s), (0.0, 0.0, 0.3, 0.1), 100.0, cell_size_m=0.1) for s in range(200)])
    assert np.all(xy[:, 0] <= 0.3) and np.all(xy[:, 1] <= 0.1)
    counts = np.bincount(np.floor(xy[:, 0] / 0.1 + 1e-9).astype(int).clip(0, 2), minlength=3)
    expected = 200 * 100.0 * 0.01
    assert np.all(np.abs(counts - expected) < Z * math.sqrt(expected)), counts


def test_thomas_counts_mean_and_overdispersion():
    bounds, lam, c, sigma = (0.0, 0.0, 40.0, 30.0), 0.05, 5.0, 3.0
    counts = counts_over_seeds(lambda r: P.thomas(r, bounds, lam, children_per_parent=c, cluster_sigma_m=sigma))
    mu = lam * 40 * 30
    s = math.sqrt(2) * sigma  # two children of one parent differ by N(0, 2 sigma^2) per axis
    var = mu + lam * c * gauss_self_overlap_1d(40, s) * gauss_self_overlap_1d(30, s)
    n = len(counts)
    z_mean = (counts.mean() - mu) / math.sqrt(var / n)
    assert abs(z_mean) < Z, (counts.mean(), mu)
    # Sample variance against the closed form; its standard error from the sample's fourth moment.
    m4 = np.mean((counts - counts.mean()) ** 4)
    se_var = math.sqrt((m4 - counts.var() ** 2) / n)
    assert abs(counts.var(ddof=1) - var) < Z * se_var, (counts.var(ddof=1), var)
    # Overdispersion: the Poisson index-of-dispersion test rejects.
    d = np.sum((counts - counts.mean()) ** 2) / counts.mean()
    assert stats.chi2.sf(d, n - 1) < ALPHA


def test_matern_counts_mean_and_hard_core():
    bounds, lam, r = (0.0, 0.0, 30.0, 30.0), 0.1, 1.5  # lambda pi r^2 = 0.71
    samples = [P.matern_hardcore(gen(s), bounds, lam, min_distance_m=r) for s in range(400)]
    counts = np.array([len(xy) for xy in samples])
    mu = lam * 900
    # A hard-core pattern is underdispersed (Var N <= lambda |A|, since its pair-correlation g <= 1),
    # so the Poisson standard error is a conservative bound.
    assert abs(counts.mean() - mu) < Z * math.sqrt(mu / len(counts)), (counts.mean(), mu)
    for xy in samples:
        assert len(cKDTree(xy).query_pairs(r)) == 0
        assert np.all((xy >= 0.0) & (xy <= 30.0))


# --------------------------------------------------------------------------------------------------
# spatial uniformity


@pytest.mark.parametrize("process", ["cells", "poisson"])
def test_spatial_uniformity_quadrats(process):
    bounds = (-10.0, 5.0, 87.0, 66.0)  # 97 m x 61 m, not a multiple of the cells or quadrats
    xy = P.generate_positions(gen(7), process, bounds, 0.5)
    assert_uniform_quadrats(xy, bounds, 8, 5)
    for axis, (lo, hi) in enumerate(((-10.0, 87.0), (5.0, 66.0))):
        p = stats.kstest(xy[:, axis], stats.uniform(lo, hi - lo).cdf).pvalue
        assert p > ALPHA, (axis, p)


def test_cells_uniform_inside_each_cell():
    xy = P.cells(gen(3), (0.0, 0.0, 30.0, 30.0), 1.0, cell_size_m=0.5)
    frac = np.mod(xy, 0.5) / 0.5
    for axis in (0, 1):
        assert stats.kstest(frac[:, axis], "uniform").pvalue > ALPHA


# --------------------------------------------------------------------------------------------------
# nearest-neighbour distances (Clark & Evans 1954)


def mean_nn_distance_m(xy: np.ndarray, bounds, guard_m: float) -> float:
    """Mean nearest-neighbour distance of the points at least guard_m inside the region (minus sampling)."""
    d, _ = cKDTree(xy).query(xy, k=2)
    inner = in_box(xy, (bounds[0] + guard_m, bounds[1] + guard_m, bounds[2] - guard_m, bounds[3] - guard_m))
    return float(d[inner, 1].mean())


def test_nearest_neighbour_distances_poisson_thomas_matern():
    bounds, lam = (0.0, 0.0, 100.0, 100.0), 0.05
    expected_m = 0.5 / math.sqrt(lam)  # Clark & Evans (1954) mean NN distance of a Poisson process
    # Guard: P(no neighbour within g) = exp(-lambda pi g^2) = exp(-20), so edge effects are negligible.
    guard_m = math.sqrt(20.0 / (math.pi * lam))
    makers = {
        "poisson": lambda r: P.poisson(r, bounds, lam),
        "thomas": lambda r: P.thomas(r, bounds, lam, children_per_parent=10.0, cluster_sigma_m=2.0),
        "matern-hardcore": lambda r: P.matern_hardcore(r, bounds, lam, min_distance_m=2.0),
    }
    ratio, z = {}, {}
    for name, make in makers.items():
        means = np.array([mean_nn_distance_m(make(gen(s)), bounds, guard_m) for s in range(30)])
        ratio[name] = means.mean() / expected_m
        z[name] = (means.mean() - expected_m) / (means.std(ddof=1) / math.sqrt(len(means)))
    assert abs(z["poisson"]) < Z, (ratio, z)
    assert ratio["thomas"] < 0.8 and z["thomas"] < -Z, (ratio, z)
    assert ratio["matern-hardcore"] > 1.1 and z["matern-hardcore"] > Z, (ratio, z)


# --------------------------------------------------------------------------------------------------
# thinning by a density map


def test_thin_callable_half_clearing():
    bounds, lam = (0.0, 0.0, 40.0, 20.0), 0.5
    calls = []

    def density(x_m, y_m):
        calls.append(np.shape(x_m))
        return np.where(x_m < 20.0, 0.0, lam)

    patterns = [P.poisson(gen(1000 + s), bounds, lam) for s in range(200)]
    kept = [P.thin(gen(s), xy, density, bounds, density_per_m2=lam) for s, xy in enumerate(patterns)]
    assert all(len(shape) == 1 for shape in calls)  # called once per pattern, with arrays
    assert all(np.all(xy[:, 0] >= 20.0) for xy in kept)
    assert_poisson_counts(np.array([len(xy) for xy in kept]), lam * 20 * 20)


def test_thin_image_orientation_and_levels(tmp_path):
    """Row 0 is the north edge: a 2 x 1 image white on top keeps only the north half."""
    bounds, lam = (0.0, 0.0, 20.0, 20.0), 0.5
    path = tmp_path / "north_forest.png"
    assert cv2.imwrite(str(path), np.array([[255], [0]], dtype=np.uint8))
    kept = [P.generate_positions(gen(s), "poisson", bounds, lam, density_map=path) for s in range(200)]
    assert all(np.all(xy[:, 1] >= 10.0) for xy in kept)
    assert_poisson_counts(np.array([len(xy) for xy in kept]), lam * 20 * 10)
    # 16-bit, west half at 0.5 (32768 / 65535), east half empty; also as a string path.
    path16 = tmp_path / "west_half.png"
    assert cv2.imwrite(str(path16), np.array([[32768, 0]], dtype=np.uint16))
    kept = [P.generate_positions(gen(s), "cells", bounds, lam, density_map=str(path16)) for s in range(200)]
    assert all(np.all(xy[:, 0] < 10.0) for xy in kept)
    assert_poisson_counts(np.array([len(xy) for xy in kept]), lam * 200 * 32768 / 65535)


def test_thin_array_nearest_pixel():
    bounds, lam = (0.0, 0.0, 3.0, 3.0), 1.0
    grid = np.zeros((3, 3), dtype=np.uint8)
    grid[0, 2] = 255  # north-east pixel only: x in [2, 3], y in [2, 3]
    xy = P.thin(gen(0), P.poisson(gen(1), bounds, 200.0), grid, bounds, density_per_m2=200.0)
    assert len(xy) > 0 and np.all(xy >= 2.0)
    # float arrays are taken as 0..1 directly; 1.0 everywhere keeps everything
    pattern = P.poisson(gen(2), bounds, lam)
    np.testing.assert_array_equal(P.thin(gen(0), pattern, np.ones((4, 5)), bounds, density_per_m2=lam), pattern)


def test_thin_empty_input_and_empty_output():
    bounds = (0.0, 0.0, 10.0, 10.0)
    out = P.thin(gen(0), np.empty((0, 2)), lambda x, y: np.zeros_like(x), bounds, density_per_m2=1.0)
    assert out.shape == (0, 2) and out.dtype == np.float64
    out = P.thin(gen(0), P.poisson(gen(1), bounds, 1.0), np.zeros((2, 2)), bounds, density_per_m2=1.0)
    assert out.shape == (0, 2) and out.dtype == np.float64


# --------------------------------------------------------------------------------------------------
# dense forests, large forests, empty results


def test_dense_one_tree_per_m2_all_processes():
    bounds, lam, mu = (0.0, 0.0, 100.0, 100.0), 1.0, 10_000.0
    for process, params, sd in [
        ("cells", {}, math.sqrt(mu)),
        ("poisson", {}, math.sqrt(mu)),
        ("matern-hardcore", {"min_distance_m": 0.5}, math.sqrt(mu)),  # underdispersed: conservative
        (
            "thomas",
            {},
            math.sqrt(mu + lam * 8.0 * gauss_self_overlap_1d(100, math.sqrt(2) * 10.0) ** 2),
        ),
    ]:
        xy = P.generate_positions(gen(11), process, bounds, lam, **params)
        assert xy.dtype == np.float64 and xy.shape[1] == 2
        assert abs(len(xy) - mu) < Z * sd, (process, len(xy))
        assert np.all((xy >= 0.0) & (xy <= 100.0)), process
    xy = P.matern_hardcore(gen(11), bounds, lam, min_distance_m=0.5)
    assert len(cKDTree(xy).query_pairs(0.5)) == 0


def test_cells_one_million_trees():
    """10 km x 10 km at 0.01 trees/m^2: 4e8 cells, 1e6 expected trees (about 0.2 s here)."""
    xy = P.cells(gen(0), (0.0, 0.0, 10_000.0, 10_000.0), 0.01)
    assert abs(len(xy) - 1e6) < Z * 1e3
    assert xy.dtype == np.float64 and xy.shape == (len(xy), 2)
    assert xy.min() >= 0.0 and xy.max() <= 10_000.0


@pytest.mark.parametrize("process", P.PROCESSES)
def test_no_trees_gives_typed_empty_array(process):
    xy = P.generate_positions(gen(0), process, (0.0, 0.0, 1.0, 1.0), 1e-9)
    assert xy.shape == (0, 2) and xy.dtype == np.float64


# --------------------------------------------------------------------------------------------------
# determinism


@pytest.mark.parametrize("process", P.PROCESSES)
def test_determinism(process):
    bounds = (0.0, 0.0, 60.0, 40.0)
    a = P.generate_positions(gen(42), process, bounds, 0.05)
    b = P.generate_positions(gen(42), process, bounds, 0.05)
    c = P.generate_positions(gen(43), process, bounds, 0.05)
    assert len(a) > 0 and a.tobytes() == b.tobytes()
    assert not (a.shape == c.shape and np.array_equal(a, c))


def test_generate_positions_matches_direct_calls():
    bounds = (0.0, 0.0, 50.0, 50.0)
    pairs = [
        (
            P.generate_positions(gen(5), "cells", bounds, 0.1, cell_size_m=1.0),
            P.cells(gen(5), bounds, 0.1, cell_size_m=1.0),
        ),
        (P.generate_positions(gen(5), "poisson", bounds, 0.1), P.poisson(gen(5), bounds, 0.1)),
        (
            P.generate_positions(gen(5), "thomas", bounds, 0.1, cluster_sigma_m=3.0),
            P.thomas(gen(5), bounds, 0.1, cluster_sigma_m=3.0),
        ),
        (
            P.generate_positions(gen(5), "matern-hardcore", bounds, 0.1, min_distance_m=1.0),
            P.matern_hardcore(gen(5), bounds, 0.1, min_distance_m=1.0),
        ),
    ]
    for got, want in pairs:
        np.testing.assert_array_equal(got, want)


def test_thin_determinism():
    bounds = (0.0, 0.0, 30.0, 30.0)
    xy = P.poisson(gen(0), bounds, 0.5)
    a = P.thin(gen(1), xy, lambda x, y: 0.25 + 0.0 * x, bounds, density_per_m2=0.5)
    b = P.thin(gen(1), xy, lambda x, y: 0.25 + 0.0 * x, bounds, density_per_m2=0.5)
    c = P.thin(gen(2), xy, lambda x, y: 0.25 + 0.0 * x, bounds, density_per_m2=0.5)
    assert a.tobytes() == b.tobytes() and not (a.shape == c.shape and np.array_equal(a, c))


# --------------------------------------------------------------------------------------------------
# bad input

B = (0.0, 0.0, 10.0, 10.0)


@pytest.mark.parametrize("process", P.PROCESSES)
@pytest.mark.parametrize(
    ("density", "message"),
    [
        (-1, r"density_per_m2 must be > 0, got -1"),
        (0.0, r"density_per_m2 must be > 0, got 0.0"),
        (math.inf, r"density_per_m2 must be finite, got inf"),
        (math.nan, r"density_per_m2 must be finite, got nan"),
        ("dense", r"density_per_m2 must be a number, got 'dense'"),
    ],
)
def test_bad_density(process, density, message):
    with pytest.raises(InputError, match=message):
        P.generate_positions(gen(0), process, B, density)


@pytest.mark.parametrize(
    ("bounds", "message"),
    [
        ((5.0, 0.0, 5.0, 10.0), r"bounds_m must have xmax_m > xmin_m, got xmin_m=5, xmax_m=5"),
        ((0.0, 3.0, 10.0, 1.0), r"bounds_m must have ymax_m > ymin_m, got ymin_m=3, ymax_m=1"),
        ((0.0, 0.0, 10.0), r"bounds_m must have 4 values .*got 3"),
        ((0.0, 0.0, math.inf, 10.0), r"bounds_m xmax_m must be finite, got inf"),
        (10.0, r"bounds_m must be \(xmin_m, ymin_m, xmax_m, ymax_m\), got 10.0"),
    ],
)
@pytest.mark.parametrize("process", P.PROCESSES)
def test_bad_bounds(process, bounds, message):
    with pytest.raises(InputError, match=message):
        P.generate_positions(gen(0), process, bounds, 0.01)


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda: P.cells(gen(0), B, 0.1, cell_size_m=0.0), r"cell_size_m must be > 0, got 0.0"),
        (lambda: P.cells(gen(0), B, 0.1, cell_size_m=-0.5), r"cell_size_m must be > 0, got -0.5"),
        (lambda: P.cells(gen(0), B, 0.1, cell_size_m=1e-12), r"cell_size_m = 1e-12 is too small"),
        (lambda: P.thomas(gen(0), B, 0.1, cluster_sigma_m=-1), r"cluster_sigma_m must be > 0, got -1"),
        (lambda: P.thomas(gen(0), B, 0.1, children_per_parent=0), r"children_per_parent must be > 0, got 0"),
        (lambda: P.matern_hardcore(gen(0), B, 0.1, min_distance_m=0), r"min_distance_m must be > 0, got 0"),
        (
            lambda: P.matern_hardcore(gen(0), B, 0.1, min_distance_m=2.0),
            r"density_per_m2 = 0.1 is too high for min_distance_m = 2: "
            r".* < 1/\(pi min_distance_m\^2\) = 0.0795775",
        ),
        (
            lambda: P.poisson(gen(0), (0.0, 0.0, 1e5, 1e5), 1.0),
            r"poisson would draw about 1e\+10 points, more than the limit of 100,000,000",
        ),
        (
            lambda: P.generate_positions(gen(0), "voronoi", B, 0.1),
            r"unknown process 'voronoi'; choose one of: cells, poisson, thomas, matern-hardcore",
        ),
        (
            lambda: P.generate_positions(gen(0), "cells", B, 0.1, min_distance_m=1.0),
            r"unknown parameter 'min_distance_m' for process 'cells'; allowed: cell_size_m",
        ),
        (
            lambda: P.generate_positions(gen(0), "poisson", B, 0.1, cell_size_m=1.0),
            r"unknown parameter 'cell_size_m' for process 'poisson'; allowed: none",
        ),
        (
            lambda: P.generate_positions(gen(0), "thomas", B, 0.1, sigma=1.0),
            r"unknown parameter 'sigma' for process 'thomas'; allowed: children_per_parent, cluster_sigma_m",
        ),
    ],
)
def test_bad_parameters(call, message):
    with pytest.raises(InputError, match=message):
        call()


def test_rng_must_be_a_generator():
    with pytest.raises(TypeError, match=r"rng must be a numpy.random.Generator, got int"):
        P.poisson(0, B, 0.1)


XY = np.array([[1.0, 1.0], [9.0, 9.0]])


@pytest.mark.parametrize(
    ("density_map", "xy", "message"),
    [
        (lambda x, y: np.full_like(x, 2.0), XY, r"density up to 2 trees/m\^2, above density_per_m2 = 1"),
        (lambda x, y: np.where(x < 5, -0.5, 0.5), XY, r"negative density, min -0.5"),
        (lambda x, y: np.full_like(x, np.nan), XY, r"non-finite density"),
        (lambda x, y: np.ones(5), XY, r"one value per point \(2\), got shape \(5,\)"),
        (np.full((2, 2), 1.5), XY, r"density_map array values must lie in 0..1 .*max 1.5"),
        (np.zeros((2, 2, 2)), XY, r"density_map array must be a non-empty 2-D array, got shape \(2, 2, 2\)"),
        (np.ones((2, 2)), np.array([[11.0, 1.0]]), r"xy_m has points outside bounds_m"),
        (np.ones((2, 2)), np.ones((3, 3)), r"xy_m must have shape \(N, 2\), got \(3, 3\)"),
        (42, XY, r"density_map must be a callable .* got int"),
    ],
)
def test_thin_bad_maps(density_map, xy, message):
    with pytest.raises(InputError, match=message):
        P.thin(gen(0), xy, density_map, B, density_per_m2=1.0)


def test_thin_bad_image_files(tmp_path):
    missing = tmp_path / "nope.png"
    with pytest.raises(InputError, match=r"density_map image '.*nope.png' does not exist"):
        P.thin(gen(0), XY, missing, B, density_per_m2=1.0)
    corrupt = tmp_path / "corrupt.png"
    corrupt.write_bytes(b"\x89PNG\r\n\x1a\n this is not an image")
    with pytest.raises(InputError, match=r"density_map image '.*corrupt.png' is not a readable image"):
        P.thin(gen(0), XY, corrupt, B, density_per_m2=1.0)
    empty = tmp_path / "empty.png"
    empty.write_bytes(b"")
    with pytest.raises(InputError, match=r"density_map image '.*empty.png' is not a readable image"):
        P.thin(gen(0), XY, str(empty), B, density_per_m2=1.0)
    colour = tmp_path / "colour.png"
    img = np.zeros((2, 2, 3), dtype=np.uint8)
    img[..., 2] = 255
    assert cv2.imwrite(str(colour), img)
    with pytest.raises(InputError, match=r"density_map image '.*colour.png' must be grayscale, got 3 colour"):
        P.thin(gen(0), XY, colour, B, density_per_m2=1.0)
    # a gray picture stored as RGB is accepted
    gray_rgb = tmp_path / "gray_rgb.png"
    assert cv2.imwrite(str(gray_rgb), np.full((2, 2, 3), 255, dtype=np.uint8))
    np.testing.assert_array_equal(P.thin(gen(0), XY, gray_rgb, B, density_per_m2=1.0), XY)


def test_cells_reports_the_fraction_walked_chunk_by_chunk(monkeypatch):
    monkeypatch.setattr(P, "_CELL_CHUNK", 64)  # many chunks in a small region
    bounds = (0.0, 0.0, 40.0, 30.0)
    seen: list[float] = []
    xy = P.generate_positions(np.random.default_rng(3), "cells", bounds, 0.2, progress=seen.append)
    assert len(seen) >= 4 and seen[-1] == 1.0
    assert np.all(np.diff(seen) >= 0) and 0 < seen[0] < 1
    # Reporting draws nothing: the same trees without a callback.
    np.testing.assert_array_equal(xy, P.generate_positions(np.random.default_rng(3), "cells", bounds, 0.2))
    done: list[float] = []
    P.generate_positions(np.random.default_rng(3), "poisson", bounds, 0.2, progress=done.append)
    assert done == [1.0]

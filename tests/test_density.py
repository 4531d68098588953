"""Gaussian mass, centroid and cell costs against independent adaptive quadrature and geometry."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
import shapely.ops
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import quad, quad_vec
from scipy.spatial import ConvexHull
from scipy.special import ndtr

from oavc.density import (
    FAR_DISTANCE,
    cell_costs,
    configuration_cost,
    gaussian_mass_centroid,
    gaussian_mass_centroids,
)

# ----------------------------------------------------------------------------------------------
# independent references
# ----------------------------------------------------------------------------------------------


def reference_moments(poly, mean, cov, position):
    """Mass, centroid and cost by nested adaptive quadrature on a triangle fan (whitened)."""
    chol = np.linalg.cholesky(cov)
    inv = np.linalg.inv(chol)
    w = (poly - mean) @ inv.T
    pw = inv @ (position - mean)
    total = np.zeros(4)
    for i in range(1, len(w) - 1):
        a, b, c = w[0], w[i], w[i + 1]
        jac = abs((b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]))

        def integrand(v, u, a=a, b=b, c=c):
            x = a + u * (b - a) + v * (c - a)
            dens = np.exp(-0.5 * x @ x) / (2.0 * np.pi)
            q = chol @ (x - pw)
            return dens * np.array([1.0, x[0], x[1], q @ q])

        def inner(u, f=integrand):
            return quad_vec(lambda v: f(v, u), 0.0, 1.0 - u, epsabs=1e-300, epsrel=1e-13)[0]

        total += jac * quad_vec(inner, 0.0, 1.0, epsabs=1e-300, epsrel=1e-13)[0]
    return total[0], mean + chol @ (total[1:3] / total[0]), total[3]


def random_polygon(rng, scale):
    pts = rng.normal(size=(int(rng.integers(3, 9)), 2)) * scale
    return pts[ConvexHull(pts).vertices]


def random_cov(rng, scale):
    a = rng.normal(size=(2, 2))
    return scale**2 * (a @ a.T + 0.05 * np.eye(2))


def whitened(poly, mean, cov):
    return (poly - mean) @ np.linalg.inv(np.linalg.cholesky(cov)).T


def mahalanobis_closest(poly, mean, cov):
    """The cell point closest to the mean in the Mahalanobis metric, via shapely."""
    chol = np.linalg.cholesky(cov)
    ring = shapely.Polygon(whitened(poly, mean, cov))
    near = shapely.ops.nearest_points(ring, shapely.Point(0.0, 0.0))[0]
    return mean + chol @ np.array([near.x, near.y]), ring.distance(shapely.Point(0.0, 0.0))


def mean_at_distance(poly, cov, direction, distance):
    """A mean on a whitened ray from the cell's vertex average at Mahalanobis ``distance``."""
    chol = np.linalg.cholesky(cov)
    center = poly.mean(axis=0)
    ring = shapely.Polygon(whitened(poly, center, cov))
    unit = np.asarray(direction) / np.linalg.norm(direction)
    lo, hi = 0.0, 1e4
    for _ in range(200):
        t = 0.5 * (lo + hi)
        lo, hi = (t, hi) if ring.distance(shapely.Point(*(t * unit))) < distance else (lo, t)
    return center + chol @ (lo * unit)


def inside(poly, point, tol=1e-9):
    """Point in the counter-clockwise convex polygon, up to tol x its diameter."""
    diam = np.max(np.linalg.norm(poly[:, None] - poly[None], axis=2))
    e = np.roll(poly, -1, axis=0) - poly
    rel = point - poly
    side = (e[:, 0] * rel[:, 1] - e[:, 1] * rel[:, 0]) / np.linalg.norm(e, axis=1)
    return bool(np.all(side >= -tol * diam))


def regime_case(seed):
    """Polygon, mean, cov with the peak within 3 sigma of the cell and sigma >= diameter / 20."""
    rng = np.random.default_rng(seed)
    while True:
        poly = random_polygon(rng, rng.uniform(0.1, 5.0))
        cov = random_cov(rng, rng.uniform(0.1, 3.0))
        mean = poly.mean(axis=0) + rng.normal(size=2) * rng.uniform(0.0, 4.0)
        w = whitened(poly, mean, cov)
        diam_w = np.max(np.linalg.norm(w[:, None] - w[None], axis=2))
        dist = shapely.Polygon(w).distance(shapely.Point(0.0, 0.0))
        if dist <= 3.0 and diam_w <= 20.0:
            return poly, mean, cov, poly[0] + rng.normal(size=2)


def diameter(poly):
    return np.max(np.linalg.norm(poly[:, None] - poly[None], axis=2))


# ----------------------------------------------------------------------------------------------
# accuracy in the stated regime
# ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", range(24))
def test_mass_centroid_and_cost_match_adaptive_quadrature(seed):
    poly, mean, cov, position = regime_case(seed)
    mass_ref, centroid_ref, cost_ref = reference_moments(poly, mean, cov, position)
    mass, centroid = gaussian_mass_centroid(poly, mean, cov)
    cost = cell_costs([poly], position[None], mean, cov)[0]
    assert abs(mass / mass_ref - 1.0) <= 1e-9
    assert np.linalg.norm(centroid - centroid_ref) <= 1e-9 * diameter(poly)
    assert abs(cost / cost_ref - 1.0) <= 1e-9


@pytest.mark.parametrize(
    "distance, tolerance",
    [(5.5, 1e-5), (6.5, 1e-5), (8.0, 1e-5), (12.0, 1e-7), (25.0, 1e-7)],
)
def test_far_path_matches_quadrature_beyond_the_switch(distance, tolerance):
    """Beyond 5 sigma the scaled path is not only finite: mass, centroid and cost match quadrature
    (relative tolerance; the centroid to tolerance / 10 x the cell diameter)."""
    rng = np.random.default_rng(int(distance * 10) if distance < 10 else int(distance))
    poly = random_polygon(rng, 2.0)
    cov = random_cov(rng, 0.5)
    mean = mean_at_distance(poly, cov, rng.normal(size=2), distance)
    position = poly[1]
    mass_ref, centroid_ref, cost_ref = reference_moments(poly, mean, cov, position)
    mass, centroid = gaussian_mass_centroid(poly, mean, cov)
    cost = cell_costs([poly], position[None], mean, cov)[0]
    assert abs(mass / mass_ref - 1.0) <= tolerance
    assert np.linalg.norm(centroid - centroid_ref) <= 0.1 * tolerance * diameter(poly)
    assert abs(cost / cost_ref - 1.0) <= tolerance


def test_continuous_across_the_far_switch():
    poly = np.array([[0.0, 0.0], [3.0, -1.0], [4.0, 2.0], [1.0, 3.0]])
    cov = np.array([[0.3, 0.1], [0.1, 0.2]])
    closest = poly[0]
    direction = np.linalg.cholesky(cov) @ np.array([-1.0, -0.3])
    direction /= np.sqrt(direction @ np.linalg.solve(cov, direction))
    below = gaussian_mass_centroid(poly, closest + (FAR_DISTANCE - 1e-9) * direction, cov)
    above = gaussian_mass_centroid(poly, closest + (FAR_DISTANCE + 1e-9) * direction, cov)
    assert abs(above[0] / below[0] - 1.0) < 1e-5
    assert np.linalg.norm(above[1] - below[1]) < 1e-6 * diameter(poly)


# ----------------------------------------------------------------------------------------------
# robustness outside the regime
# ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", range(4))
def test_far_peak_centroid_stays_inside_and_tends_to_mahalanobis_closest_point(seed):
    rng = np.random.default_rng(100 + seed)
    poly = random_polygon(rng, 3.0)
    base_cov = random_cov(rng, 0.4)
    mean = mean_at_distance(poly, base_cov, rng.normal(size=2), 5.0)
    target, _ = mahalanobis_closest(poly, mean, base_cov)  # the same for every scaled cov
    gaps = []
    for sigmas in [5.0, 7.0, 10.0, 15.0, 20.0, 30.0, 40.0, 50.0]:
        cov = base_cov * (5.0 / sigmas) ** 2  # the peak moves away in sigma units
        assert mahalanobis_closest(poly, mean, cov)[1] == pytest.approx(sigmas, rel=1e-9)
        mass, centroid = gaussian_mass_centroid(poly, mean, cov)
        assert np.isfinite(mass) and mass >= 0.0
        assert np.all(np.isfinite(centroid))
        assert inside(poly, centroid)
        gaps.append(np.linalg.norm(centroid - target))
    assert all(later < earlier for earlier, later in zip(gaps, gaps[1:], strict=False))
    assert gaps[-1] < 0.05 * gaps[0]
    assert mass == 0.0  # 50 sigma: the mass underflows, the centroid is still valid


def test_sharp_peak_inside_a_big_cell():
    big = np.array([[-50.0, -50.0], [50.0, -50.0], [50.0, 50.0], [-50.0, 50.0]])
    mean = np.array([3.0, -7.0])
    mass, centroid = gaussian_mass_centroid(big, mean, 1e-6 * np.eye(2))
    assert mass == pytest.approx(1.0, abs=1e-12)
    assert np.linalg.norm(centroid - mean) < 1e-12
    # half a sigma from the right edge: the mass is the 1-D normal mass Phi(0.5)
    sigma = 1e-3
    mean = np.array([50.0 - 0.5 * sigma, 0.0])
    mass, centroid = gaussian_mass_centroid(big, mean, sigma**2 * np.eye(2))
    assert mass == pytest.approx(ndtr(0.5), rel=1e-12)
    expected_shift = -sigma * np.exp(-0.125) / np.sqrt(2 * np.pi) / ndtr(0.5)
    assert centroid[0] - mean[0] == pytest.approx(expected_shift, rel=1e-9)


def test_huge_cell_holding_the_peak_has_unit_mass():
    huge = np.array([[-1e4, -1e4], [1e4, -1e4], [1e4, 1e4], [-1e4, 1e4]])
    mass, centroid = gaussian_mass_centroid(huge, [1.0, 2.0], [[4.0, 1.0], [1.0, 2.0]])
    assert mass == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(centroid, [1.0, 2.0], atol=1e-9)


@pytest.mark.parametrize("cov", [np.array([[1.0, 1.0], [1.0, 1.0]]), np.diag([1.0, 1e-14])])
def test_nearly_singular_covariance_gives_the_line_density(cov):
    poly = np.array([[-0.5, -1.0], [2.0, -0.8], [1.5, 1.2], [-1.0, 0.5]])
    mean = np.array([0.2, 0.1])
    axis = np.linalg.eigh(cov)[1][:, -1]
    sigma = np.sqrt(np.linalg.eigvalsh(cov)[-1])
    line = shapely.LineString([mean - 100 * axis, mean + 100 * axis])
    ends = np.asarray(shapely.intersection(line, shapely.Polygon(poly)).coords)
    t = np.sort((ends - mean) @ axis / sigma)
    expected_mass = ndtr(t[1]) - ndtr(t[0])
    density_diff = np.exp(-0.5 * t[0] ** 2) - np.exp(-0.5 * t[1] ** 2)
    expected_centroid = mean + axis * sigma * density_diff / np.sqrt(2 * np.pi) / expected_mass
    mass, centroid = gaussian_mass_centroid(poly, mean, cov)
    assert mass == pytest.approx(expected_mass, rel=1e-5)
    np.testing.assert_allclose(centroid, expected_centroid, atol=1e-5)


def test_sliver_cell():
    length, width = 2.0, 1e-7
    sliver = np.array([[0.0, 0.0], [length, 0.0], [length, width]])
    mean, cov = np.array([0.5, 0.3]), np.array([[0.5, 0.1], [0.1, 0.3]])
    inv = np.linalg.inv(cov)
    norm = 1.0 / (2 * np.pi * np.sqrt(np.linalg.det(cov)))

    def density(x):
        r = np.array([x, 0.0]) - mean
        return norm * np.exp(-0.5 * r @ inv @ r)

    # thin in y: mass = int_0^L density(x, 0) * width * x / L dx (relative error O(width))
    mass_ref = quad(lambda x: density(x) * width * x / length, 0, length, epsrel=1e-12)[0]
    x_ref = quad(lambda x: x * density(x) * width * x / length, 0, length, epsrel=1e-12)[0]
    mass, centroid = gaussian_mass_centroid(sliver, mean, cov)
    assert mass == pytest.approx(mass_ref, rel=1e-6)
    assert centroid[0] == pytest.approx(x_ref / mass_ref, rel=1e-6)
    assert inside(sliver, centroid, tol=1e-12)
    degenerate = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]])
    mass, centroid = gaussian_mass_centroid(degenerate, mean, cov)
    assert abs(mass) < 1e-15 and np.all(np.isfinite(centroid)) and 0 <= centroid[0] <= 2


@pytest.mark.parametrize("where", [[0.3, -0.2], [40.0, 25.0]])
def test_cell_of_coincident_vertices_has_zero_mass_and_its_point_as_centroid(where):
    point = np.array(where)
    cells = [np.array([point]), np.array([point, point, point])]
    masses, centroids = gaussian_mass_centroids(cells, [0.0, 0.0], np.diag([1.0, 0.5]))
    assert np.all(masses == 0.0)
    np.testing.assert_allclose(centroids, [point, point], atol=1e-12)


def test_mean_on_a_vertex_and_on_an_edge():
    square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    quarter = ndtr(2.0) - 0.5  # sigma = 0.5
    mass, _ = gaussian_mass_centroid(square, [0.0, 0.0], 0.25 * np.eye(2))
    assert mass == pytest.approx(quarter**2, rel=1e-12)
    mass, centroid = gaussian_mass_centroid(square, [0.5, 0.0], 0.25 * np.eye(2))
    assert mass == pytest.approx(quarter * 2 * (ndtr(1.0) - 0.5), rel=1e-12)
    assert centroid[0] == pytest.approx(0.5, abs=1e-12)


def test_clockwise_polygon_is_reoriented():
    poly = np.array([[0.0, 0.0], [2.0, 0.5], [1.0, 2.0]])
    ccw = gaussian_mass_centroid(poly, [0.5, 0.5], np.eye(2))
    cw = gaussian_mass_centroid(poly[::-1], [0.5, 0.5], np.eye(2))
    assert cw[0] == pytest.approx(ccw[0], rel=1e-14)
    np.testing.assert_allclose(cw[1], ccw[1], rtol=1e-14)


# ----------------------------------------------------------------------------------------------
# batching and additivity
# ----------------------------------------------------------------------------------------------


def test_batch_equals_single_with_per_cell_densities_and_empty_cells():
    rng = np.random.default_rng(7)
    cells = [random_polygon(rng, rng.uniform(0.2, 3.0)) + rng.normal(size=2) for _ in range(12)]
    cells[3] = np.zeros((0, 2))
    means = rng.normal(size=(12, 2)) * 3.0
    means[5] += 40.0  # one far cell
    covs = np.stack([random_cov(rng, rng.uniform(0.2, 1.0)) for _ in range(12)])
    masses, centroids = gaussian_mass_centroids(cells, means, covs)
    assert masses.shape == (12,) and centroids.shape == (12, 2)
    for i, cell in enumerate(cells):
        mass, centroid = gaussian_mass_centroid(cell, means[i], covs[i])
        assert masses[i] == pytest.approx(mass, rel=1e-11, abs=1e-300)
        np.testing.assert_allclose(centroids[i], centroid, rtol=1e-11, atol=1e-11)
    assert masses[3] == 0.0 and np.all(np.isnan(centroids[3]))
    shared = gaussian_mass_centroids(cells, means[0], covs[0])[0]
    assert shared[0] == pytest.approx(masses[0], rel=1e-13)
    costs = cell_costs(cells, means, means[0], covs[0])
    assert costs[3] == 0.0 and np.all(costs >= 0.0)


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    offset=st.floats(0.0, 60.0),
    angle=st.floats(0.0, np.pi),
)
def test_mass_and_first_moment_add_up_when_a_cell_is_split(seed, offset, angle):
    rng = np.random.default_rng(seed)
    poly = random_polygon(rng, 1.5)
    cov = random_cov(rng, 0.3)
    mean = poly.mean(axis=0) + np.linalg.cholesky(cov) @ (offset * rng.normal(size=2) / 1.5)
    cut = shapely.LineString(
        [
            poly.mean(0) - 10 * np.array([np.cos(angle), np.sin(angle)]),
            poly.mean(0) + 10 * np.array([np.cos(angle), np.sin(angle)]),
        ]
    )
    pieces = [
        shapely.orient_polygons(g) for g in shapely.ops.split(shapely.Polygon(poly), cut).geoms
    ]
    parts = [np.asarray(g.exterior.coords)[:-1] for g in pieces]
    whole_mass, whole_centroid = gaussian_mass_centroid(poly, mean, cov)
    masses, centroids = gaussian_mass_centroids(parts, mean, cov)
    assert np.all(np.isfinite(centroids))
    assert all(inside(p, c) for p, c in zip(parts, centroids, strict=True))
    if whole_mass > 1e-250:
        assert masses.sum() == pytest.approx(whole_mass, rel=1e-7)
        moment = (masses[:, None] * centroids).sum(axis=0) / masses.sum()
        assert np.linalg.norm(moment - whole_centroid) <= 1e-6 * diameter(poly)


# ----------------------------------------------------------------------------------------------
# configuration cost
# ----------------------------------------------------------------------------------------------


def clipped_voronoi_cells(positions, bounds):
    """Plain Voronoi cells of the agents clipped to the arena, counter-clockwise, via shapely."""
    box = shapely.box(*bounds)
    regions = shapely.voronoi_polygons(shapely.MultiPoint(positions), extend_to=box, ordered=True)
    cells = []
    for region in regions.geoms:
        clipped = shapely.orient_polygons(shapely.intersection(region, box))
        cells.append(np.asarray(clipped.exterior.coords)[:-1])
    return cells


def test_cell_costs_sum_to_the_configuration_cost():
    rng = np.random.default_rng(3)
    bounds = (0.0, 0.0, 10.0, 8.0)
    positions = rng.uniform((0, 0), (10, 8), size=(7, 2))
    mean, cov = np.array([4.0, 5.0]), np.array([[1.5, 0.3], [0.3, 0.8]])
    cells = clipped_voronoi_cells(positions, bounds)
    total = cell_costs(cells, positions, mean, cov).sum()
    assert configuration_cost(positions, bounds, mean, cov) == pytest.approx(total, rel=1e-10)
    # an independent check of H: adaptive quadrature of min_i |q - p_i|^2 phi(q) over the arena
    inv, norm = np.linalg.inv(cov), 1.0 / (2 * np.pi * np.sqrt(np.linalg.det(cov)))

    def integrand(y, x):
        q = np.array([x, y])
        r = q - mean
        return np.min(np.sum((positions - q) ** 2, axis=1)) * norm * np.exp(-0.5 * r @ inv @ r)

    from scipy.integrate import dblquad

    direct = dblquad(integrand, 0.0, 10.0, 0.0, 8.0, epsabs=1e-7, epsrel=1e-6)[0]
    assert total == pytest.approx(direct, rel=1e-4)


def test_configuration_cost_skips_only_cells_where_the_density_is_zero():
    """A narrow density among 60 agents: H from the cells near it equals the sum over all
    cells (the others' terms are exactly 0.0), and a broad density uses every cell."""
    rng = np.random.default_rng(8)
    bounds = (0.0, 0.0, 40.0, 40.0)
    positions = rng.uniform((0, 0), (40, 40), size=(60, 2))
    cells = clipped_voronoi_cells(positions, bounds)
    for std in (0.05, 0.2, 30.0):
        mean, cov = np.array([21.0, 17.0]), np.array([[1.0, 0.2], [0.2, 0.6]]) * std**2
        every = cell_costs(cells, positions, mean, cov)
        distance = np.hypot(*(positions - mean).T)
        far = distance > distance.min() + 2 * 40.0 * std * np.sqrt(
            np.linalg.eigvalsh(cov / std**2)[-1]
        )
        assert (far.any() and not far.all()) if std < 1 else not far.any()
        assert np.all(every[far] == 0.0)  # the skipped terms are exactly zero
        got = configuration_cost(positions, bounds, mean, cov)
        assert got == pytest.approx(every.sum(), rel=1e-10)


def test_configuration_cost_falls_as_agents_close_in_on_the_mean():
    bounds = (0.0, 0.0, 20.0, 20.0)
    mean, cov = np.array([12.0, 7.0]), np.array([[2.0, 0.5], [0.5, 1.0]])
    start = np.array([[2.0, 2.0], [18.0, 3.0], [17.0, 18.0], [3.0, 16.0], [10.0, 19.0]])
    costs = [
        configuration_cost(mean + lam * (start - mean), bounds, mean, cov)
        for lam in (1.0, 0.8, 0.6, 0.4, 0.25)
    ]
    assert all(later < earlier for earlier, later in zip(costs, costs[1:], strict=False))


# ----------------------------------------------------------------------------------------------
# the planner tick's fast path against the general path
# ----------------------------------------------------------------------------------------------


def tick_like_cells(rng, count):
    """Counter-clockwise convex cells spread over a 12 m square, some empty."""
    cells = [random_polygon(rng, 0.8) + rng.uniform(0.0, 12.0, 2) for _ in range(count)]
    cells[int(rng.integers(count))] = np.zeros((0, 2))
    return cells


@pytest.mark.parametrize("sigma", [0.1, 0.7, 3.0])
@pytest.mark.parametrize("form", ["shared", "identical rows", "per agent"])
@pytest.mark.parametrize("seed", range(3))
def test_tick_fast_path_agrees_with_the_general_path(sigma, form, seed):
    from oavc.density import _fast_mass_centroids, _Moments

    rng = np.random.default_rng(seed)
    n = 10
    cells = tick_like_cells(rng, n)
    mean, cov = np.array([6.0, 6.0]), sigma**2 * np.array([[1.0, 0.3], [0.3, 0.6]])
    if form == "identical rows":
        mean, cov = np.tile(mean, (n, 1)), np.tile(cov, (n, 1, 1))
    elif form == "per agent":
        mean = mean + 0.05 * rng.normal(size=(n, 2))
        cov = cov * (1.0 + 0.1 * rng.uniform(size=(n, 1, 1)))
    fast = _fast_mass_centroids(cells, mean, cov)
    assert fast is not None  # ordinary cells take the fast path
    general = _Moments(cells, mean, cov)
    nonempty = np.array([len(c) > 0 for c in cells])
    np.testing.assert_allclose(fast[0], general.mass(), rtol=1e-10, atol=0.0)
    assert np.all(fast[0][~nonempty] == 0.0) and np.all(np.isnan(fast[1][~nonempty]))
    np.testing.assert_allclose(fast[1][nonempty], general.centroid()[nonempty], atol=1e-10)
    for cell, centroid in zip(cells, fast[1], strict=True):
        if len(cell):
            assert inside(cell, centroid, tol=1e-12)


def test_identical_per_agent_densities_give_the_shared_result():
    rng = np.random.default_rng(7)
    cells = tick_like_cells(rng, 6)
    mean, cov = np.array([5.0, 6.0]), np.array([[0.5, 0.1], [0.1, 0.3]])
    shared = gaussian_mass_centroids(cells, mean, cov)
    rows = gaussian_mass_centroids(cells, np.tile(mean, (6, 1)), np.tile(cov, (6, 1, 1)))
    np.testing.assert_array_equal(rows[0], shared[0])
    np.testing.assert_array_equal(rows[1], shared[1])


def test_a_bad_row_among_identical_per_agent_covariances_is_rejected():
    cells = [np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])] * 3
    covs = np.tile(np.eye(2), (3, 1, 1))
    covs[2, 0, 0] = np.nan
    with pytest.raises(ValueError):
        gaussian_mass_centroids(cells, [0.0, 0.0], covs)
    covs[2, 0, 0] = -1.0
    with pytest.raises(ValueError):
        gaussian_mass_centroids(cells, [0.0, 0.0], covs)


# ----------------------------------------------------------------------------------------------
# bad input
# ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("vertices", "mean", "cov"),
    [
        (np.ones((3, 3)), [0, 0], np.eye(2)),
        ([[0, 0], [1, 0], [np.nan, 1]], [0, 0], np.eye(2)),
        ([[0, 0], [1, 0], [0, 1]], [0, 0, 0], np.eye(2)),
        ([[0, 0], [1, 0], [0, 1]], [0, np.inf], np.eye(2)),
        ([[0, 0], [1, 0], [0, 1]], [0, 0], [[1, 0.5], [0.0, 1]]),
        ([[0, 0], [1, 0], [0, 1]], [0, 0], [[1, 2], [2, 1]]),
        ([[0, 0], [1, 0], [0, 1]], [0, 0], np.zeros((2, 2))),
        ([[0, 0], [1, 0], [0, 1]], [0, 0], np.eye(3)),
    ],
)
def test_bad_input_is_rejected(vertices, mean, cov):
    with pytest.raises(ValueError):
        gaussian_mass_centroid(vertices, mean, cov)


def test_empty_polygon():
    mass, centroid = gaussian_mass_centroid(np.zeros((0, 2)), [0.0, 0.0], np.eye(2))
    assert mass == 0.0 and np.all(np.isnan(centroid))


def _clutter_cells(seed: int):
    """A CellSet of 10 agents among 30 random obstacles in an 8 m square (m)."""
    from oavc.geometry import compute_cells

    rng = np.random.default_rng(seed)
    obstacles = np.column_stack([rng.uniform(0, 8, (30, 2)), rng.uniform(0.2, 0.6, 30)])
    agents: list[np.ndarray] = []
    while len(agents) < 10:
        q = rng.uniform(0.3, 7.7, 2)
        clear = np.hypot(*(obstacles[:, :2] - q).T) - obstacles[:, 2] > 0.3
        if clear.all() and all(np.hypot(*(q - a)) > 0.6 for a in agents):
            agents.append(q)
    return compute_cells(np.array(agents), obstacles, (0, 0, 8, 8), "oavc", 0.1)


@pytest.mark.parametrize("seed", range(8))
def test_flat_mass_centroids_equal_the_list_form(seed):
    from oavc.density import flat_mass_centroids

    cells = _clutter_cells(seed)
    rng = np.random.default_rng(seed)
    means = rng.uniform(0, 8, (10, 2))
    covariances = np.tile(np.diag([1.0, 0.5]), (10, 1, 1)) * rng.uniform(0.01, 4.0, (10, 1, 1))
    for mean, cov in ((means, covariances), (means[0], covariances[0])):
        flat = flat_mass_centroids(cells.flat, 10, mean, cov)
        listed = gaussian_mass_centroids(cells.vertices, mean, cov)
        np.testing.assert_array_equal(flat[0], listed[0])
        np.testing.assert_array_equal(flat[1], listed[1])


def test_flat_mass_centroids_reorder_owners_and_reject_bad_input():
    from oavc.density import flat_mass_centroids
    from oavc.geometry import FlatVertices

    square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    flat = FlatVertices(np.concatenate([square + 2.0, square]), [0, 4], [4, 8], [2, 0])
    masses, centroids = flat_mass_centroids(flat, 3, [0.0, 0.0], np.eye(2))
    expected = gaussian_mass_centroids([square, np.zeros((0, 2)), square + 2.0], [0, 0], np.eye(2))
    np.testing.assert_allclose(masses, expected[0], rtol=1e-13)
    np.testing.assert_allclose(centroids, expected[1], rtol=1e-13)
    with pytest.raises(ValueError, match="owners"):
        flat_mass_centroids(flat._replace(owners=[0, 0]), 3, [0.0, 0.0], np.eye(2))
    with pytest.raises(ValueError, match="at least 3"):
        flat_mass_centroids(flat._replace(ends=[2, 8]), 3, [0.0, 0.0], np.eye(2))


@pytest.mark.parametrize("reordered", [False, True])
def test_flat_mass_centroids_equal_the_list_form_where_the_fast_path_gives_up(reordered):
    """A mean on a cell's vertex (the general path), the cells stacked in agent order (the
    general path is taken at once) or not (the list form is tried again): the same numbers."""
    from oavc import density
    from oavc.density import flat_mass_centroids
    from oavc.geometry import FlatVertices

    cells = _clutter_cells(3)
    flat = cells.flat
    if reordered:
        order = [4, 0, 9, 1, 2, 3, 5, 6, 7, 8]
        counts = [flat.ends[c] - flat.starts[c] for c in order]
        ends = np.cumsum(counts).tolist()
        flat = FlatVertices(
            np.concatenate([flat.vertices[flat.starts[c] : flat.ends[c]] for c in order]),
            [0, *ends[:-1]],
            ends,
            [flat.owners[c] for c in order],
        )
    first = cells.vertices[0]
    mean = first[0].copy()  # a vertex of the first cell: on two of its edge lines
    cov = np.array([[0.8, 0.1], [0.1, 0.5]])
    assert density._fast_mass_centroids(cells.vertices, mean, cov) is None
    masses, centroids = flat_mass_centroids(flat, 10, mean, cov)
    listed = gaussian_mass_centroids(cells.vertices, mean, cov)
    np.testing.assert_array_equal(masses, listed[0])
    np.testing.assert_array_equal(centroids, listed[1])
    assert np.isfinite(centroids).all() and masses.sum() > 0.0


def test_shared_cholesky_is_remembered_by_bits_and_errors_every_time():
    """The remembered factors of a (2, 2) covariance are the formula's, -0.0 keeps its sign
    (the cache key is the bits), and a bad covariance raises at every call."""
    from oavc.density import COV_REGULARIZATION, _as_cholesky

    for cov in ([[0.3, 0.0], [0.0, 0.2]], [[0.3, -0.0], [-0.0, 0.2]], [[0.5, 0.1], [0.1, 0.4]]):
        c = np.array(cov)
        reg = COV_REGULARIZATION * (c[0, 0] + c[1, 1])
        l00 = np.sqrt(c[0, 0] + reg)
        l10 = 0.5 * (c[0, 1] + c[1, 0]) / l00
        d11 = c[1, 1] + reg
        expected = (l00, l10, np.sqrt(max(d11 - l10 * l10, COV_REGULARIZATION * d11)))
        for _ in range(2):
            got = _as_cholesky(c, 3)
            assert np.array_equal(np.signbit(got), np.signbit(expected)) and got == expected
    for _ in range(2):
        with pytest.raises(ValueError, match="symmetric"):
            _as_cholesky(np.array([[1.0, 0.5], [0.0, 1.0]]), 3)
        with pytest.raises(ValueError, match="non-finite"):
            _as_cholesky(np.array([[np.nan, 0.0], [0.0, 1.0]]), 3)

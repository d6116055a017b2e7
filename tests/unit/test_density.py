"""LPDensity: optimality of the Eq. 9 LP against an independent solve, density properties, periodic dims, cv."""

import numpy as np
import pytest
from scipy import stats
from scipy.optimize import linprog
from scipy.special import logsumexp

from shared.density import (
    CV_MULTIPLIERS,
    ROW_GENERATION_MAX_DIMS,
    LPDensity,
    auto_solver,
    cv_kernel_bandwidth,
    gaussian_kernel_matrix,
    kernel_cdf_matrix,
    log_gaussian_kernel_matrix,
    scott_bandwidth,
)
from shared.periodic import wrap_dims


def mixture(n, d, seed):
    """A seeded three-component Gaussian mixture in d dimensions."""
    rng = np.random.default_rng(seed)
    means = np.array([[-1.0] * d, [1.0] * d, [0.0] + [2.0] * (d - 1)])
    return means[rng.integers(0, 3, n)] + 0.5 * rng.standard_normal((n, d))


def eq9_by_linprog(Y, h, nu):
    """Objective of Eq. 9 built from scratch: variables (π, σ, ξ⁺, ξ⁻), two inequality blocks, the simplex."""
    n = Y.shape[0]
    ecdf = np.array([np.mean(np.all(Y <= y, axis=1)) for y in Y])
    kt = np.prod(stats.norm.cdf((Y[:, None, :] - Y[None, :, :]) / h), axis=2)
    eye, zero, ones = np.eye(n), np.zeros((n, n)), np.ones((n, 1))
    cost = np.concatenate([np.zeros(n), [nu], np.full(2 * n, 1.0 / n)])
    a_ub = np.block([[-kt, -ones, -eye, zero], [kt, -ones, zero, -eye]])
    b_ub = np.concatenate([-ecdf, ecdf])
    a_eq = np.concatenate([np.ones(n), np.zeros(2 * n + 1)])[None, :]
    result = linprog(cost, A_ub=a_ub, b_ub=b_ub, A_eq=a_eq, b_eq=[1.0], bounds=(0, None), method="highs")
    assert result.status == 0
    return result.fun, ecdf, kt


@pytest.mark.parametrize("n, d, h", [(50, 1, 0.3), (60, 2, 0.4)])
def test_dense_objective_matches_an_independent_linprog_solve(n, d, h):
    Y = mixture(n, d, seed=n)
    expected, ecdf, kt = eq9_by_linprog(Y, h, nu=0.01)
    fit = LPDensity(bandwidth=h, nu=0.01, solver="dense").fit(Y)
    assert fit.objective_ == pytest.approx(expected, rel=1e-6)
    assert fit.solver_ == "dense" and fit.n_samples_ == n
    # weights on the simplex, centres are data points
    assert np.all(fit.weights_ > 0) and fit.weights_.sum() == pytest.approx(1.0, abs=1e-12)
    assert fit.weights_.size < n  # the LP is sparse
    assert all(np.any(np.all(Y == c, axis=1)) for c in fit.centers_)
    # the reported objective is ν·σ + mean hinge loss of the returned mixture's CDF error
    pi = np.zeros(n)
    for c, w in zip(fit.centers_, fit.weights_):
        pi[np.all(Y == c, axis=1)] = w
    error = np.abs(ecdf - kt @ pi)
    hinge = np.maximum(0.0, error - fit.sigma_).mean()
    assert 0.01 * fit.sigma_ + hinge == pytest.approx(fit.objective_, rel=1e-6)
    # and cdf() is that mixture CDF
    np.testing.assert_allclose(fit.cdf(Y), kt @ pi, atol=1e-12)


@pytest.mark.parametrize("n, d, h, periodic", [
    (400, 1, 0.2, None),
    (400, 2, 0.4, None),
    (300, 2, 0.4, {1: (-np.pi, np.pi)}),
])
def test_colgen_reaches_the_dense_optimum(n, d, h, periodic):
    Y = mixture(n, d, seed=7 + d)
    dense = LPDensity(bandwidth=h, solver="dense", periodic=periodic).fit(Y)
    colgen = LPDensity(bandwidth=h, solver="colgen", periodic=periodic).fit(Y)
    assert colgen.solver_ == "colgen"
    assert colgen.objective_ == pytest.approx(dense.objective_, rel=1e-6)
    assert colgen.sigma_ == pytest.approx(dense.sigma_, rel=1e-4, abs=1e-9)
    np.testing.assert_allclose(colgen.pdf(Y[:50]), dense.pdf(Y[:50]), rtol=1e-3)


@pytest.mark.parametrize("n, d, h, nu", [
    (300, 2, 0.4, 0.01),
    (300, 8, 0.3, 1.0),     # ν = 1: the margin is 0, every row with an error counts
])
def test_column_generation_over_every_row_reaches_the_dense_optimum(n, d, h, nu):
    Y = mixture(n, d, seed=11 + d)
    dense = LPDensity(bandwidth=h, nu=nu, solver="dense").fit(Y)
    columns = LPDensity(bandwidth=h, nu=nu, solver="columns").fit(Y)
    assert columns.solver_ == "columns"
    assert columns.objective_ == pytest.approx(dense.objective_, rel=1e-6)
    assert columns.sigma_ == pytest.approx(dense.sigma_, rel=1e-4, abs=1e-9)
    np.testing.assert_allclose(columns.pdf(Y[:50]), dense.pdf(Y[:50]), rtol=1e-3)


def test_interior_reaches_the_same_optimum_with_more_components_where_it_is_degenerate():
    Y = np.sort(np.random.default_rng(3).uniform(0.0, 3.0, size=(300, 1)), axis=0)  # a narrow kernel: degenerate
    vertex = LPDensity(bandwidth=0.02, nu=0.01, solver="dense").fit(Y)
    interior = LPDensity(bandwidth=0.02, nu=0.01, solver="interior").fit(Y)
    assert interior.solver_ == "interior"
    assert interior.objective_ == pytest.approx(vertex.objective_, rel=1e-5, abs=1e-9)
    assert len(interior.weights_) > 1.5 * len(vertex.weights_)
    assert interior.weights_.sum() == pytest.approx(1.0)


def test_auto_solver_switches_by_sample_count():
    assert LPDensity(bandwidth=0.3).fit(mixture(80, 1, 1)).solver_ == "dense"
    assert LPDensity(bandwidth=0.3).fit(mixture(900, 1, 1)).solver_ == "colgen"


def test_auto_solver_stops_generating_rows_above_the_dimension_limit():
    assert auto_solver(500, 16) == "dense"
    assert auto_solver(501, ROW_GENERATION_MAX_DIMS) == "colgen"
    assert auto_solver(501, ROW_GENERATION_MAX_DIMS + 1) == "columns"
    assert LPDensity(bandwidth=0.5, nu=1.0).fit(mixture(600, ROW_GENERATION_MAX_DIMS + 1, 1)).solver_ == "columns"


def test_pdf_integrates_to_one_in_1d_and_2d():
    fit1 = LPDensity(bandwidth=0.3).fit(mixture(120, 1, 2))
    grid = np.linspace(-6, 6, 4001)[:, None]
    assert np.trapezoid(fit1.pdf(grid), grid[:, 0]) == pytest.approx(1.0, abs=1e-6)

    fit2 = LPDensity(bandwidth=[0.3, 0.5]).fit(mixture(120, 2, 3))
    gx, gy = np.linspace(-5, 5, 301), np.linspace(-5, 7, 361)
    points = np.stack(np.meshgrid(gx, gy, indexing="ij"), axis=-1).reshape(-1, 2)
    values = fit2.pdf(points).reshape(gx.size, gy.size)
    assert np.trapezoid(np.trapezoid(values, gy, axis=1), gx) == pytest.approx(1.0, abs=1e-4)
    np.testing.assert_allclose(fit2.bandwidth_, [0.3, 0.5])
    np.testing.assert_allclose(np.log(fit2.pdf(points[:100])), fit2.logpdf(points[:100]), rtol=1e-12)


def test_marginal_equals_numerically_integrating_out_a_dimension():
    fit = LPDensity(bandwidth=[0.3, 0.4]).fit(mixture(150, 2, 4))
    marginal = fit.marginal([0])
    assert marginal.centers_.shape == (fit.weights_.size, 1)
    xs = np.array([-1.5, -0.3, 0.0, 0.8, 2.0])
    ys = np.linspace(-6, 8, 2801)
    joint = fit.pdf(np.stack(np.broadcast_arrays(xs[:, None], ys[None, :]), axis=-1).reshape(-1, 2))
    integrated = np.trapezoid(joint.reshape(xs.size, ys.size), ys, axis=1)
    np.testing.assert_allclose(marginal.pdf(xs[:, None]), integrated, rtol=1e-6)
    # dims can also be reordered
    swapped = fit.marginal([1, 0])
    np.testing.assert_allclose(swapped.pdf(fit.centers_[:, ::-1]), fit.pdf(fit.centers_), rtol=1e-12)


def test_samples_follow_the_fitted_density():
    fit = LPDensity(bandwidth=0.25).fit(mixture(200, 1, 5))
    draws = fit.sample(3000, np.random.default_rng(11))
    assert draws.shape == (3000, 1)
    result = stats.kstest(draws[:, 0], lambda x: fit.cdf(np.asarray(x)[:, None]))
    assert result.pvalue > 0.01
    # a clearly different bandwidth is rejected by the same test (the test has power)
    wider = fit.marginal([0])
    wider.bandwidth_ = fit.bandwidth_ * 3
    assert stats.kstest(draws[:, 0], lambda x: wider.cdf(np.asarray(x)[:, None])).pvalue < 1e-6
    np.testing.assert_array_equal(fit.sample(10, np.random.default_rng(3)), fit.sample(10, np.random.default_rng(3)))


def test_periodic_dimension_wraps_across_the_cut():
    rng = np.random.default_rng(6)
    # headings clustered around ±π: half just below +π, half just above −π
    heading = np.pi + 0.3 * rng.standard_normal(200)
    Y = np.stack([heading, rng.standard_normal(200)], axis=1)
    periodic = {0: (-np.pi, np.pi)}
    fit = LPDensity(bandwidth=[0.3, 0.5], periodic=periodic).fit(Y)
    assert np.all((fit.centers_[:, 0] >= -np.pi) & (fit.centers_[:, 0] < np.pi))
    eps = 1e-7
    below_cut, above_cut = fit.pdf(np.array([[np.pi - eps, 0.0], [-np.pi + eps, 0.0]]))
    assert below_cut == pytest.approx(above_cut, rel=1e-5)
    assert below_cut > 10 * fit.pdf(np.array([[0.0, 0.0]]))[0]
    # a point given outside the period is the same as its wrapped image
    assert fit.pdf(np.array([[np.pi + 0.2, 0.1]]))[0] == pytest.approx(fit.pdf(np.array([[-np.pi + 0.2, 0.1]]))[0])
    # integrates to 1 over the period × the line
    gx, gy = np.linspace(-np.pi, np.pi, 361), np.linspace(-6, 6, 241)
    points = np.stack(np.meshgrid(gx, gy, indexing="ij"), axis=-1).reshape(-1, 2)
    values = fit.pdf(points).reshape(gx.size, gy.size)
    assert np.trapezoid(np.trapezoid(values, gy, axis=1), gx) == pytest.approx(1.0, abs=1e-4)
    # marginal CDF of the heading covers the period exactly
    heading_only = fit.marginal([0])
    assert heading_only.cdf(np.array([[np.pi - 1e-12]]))[0] == pytest.approx(1.0, abs=1e-9)
    assert heading_only.cdf(np.array([[-np.pi]]))[0] == pytest.approx(0.0, abs=1e-9)
    draws = fit.sample(500, np.random.default_rng(1))
    assert np.all((draws[:, 0] >= -np.pi) & (draws[:, 0] < np.pi))
    # the same data without the periodic treatment would put a hole at the cut
    flat = LPDensity(bandwidth=[0.3, 0.5]).fit(wrap_dims(Y, periodic))
    assert flat.pdf(np.array([[np.pi - eps, 0.0]]))[0] < 0.7 * below_cut


def test_cv_picks_an_interior_bandwidth_that_predicts_better_than_the_grid_ends():
    train, test = mixture(240, 1, 8), mixture(2000, 1, 9)
    fit = LPDensity(bandwidth="cv").fit(train)
    scores = fit.cv_scores_
    best = int(np.argmax(scores))
    assert 0 < best < scores.size - 1
    np.testing.assert_allclose(fit.bandwidth_, fit.cv_bandwidths_[best])
    held_out = {}
    for g in (0, best, scores.size - 1):
        held_out[g] = LPDensity(bandwidth=fit.cv_bandwidths_[g]).fit(train).logpdf(test).mean()
    assert held_out[best] > held_out[0] + 0.05
    assert held_out[best] > held_out[scores.size - 1] + 0.05



def test_cv_kernel_bandwidth_is_an_interior_width_that_predicts_better_than_the_grid_ends():
    train, test = mixture(240, 2, 8), mixture(2000, 2, 9)
    h = cv_kernel_bandwidth(train)
    grid = CV_MULTIPLIERS[:, None] * scott_bandwidth(train)[None, :]
    best = int(np.argmin(np.abs(grid - h).sum(axis=1)))
    assert 0 < best < len(grid) - 1 and np.allclose(grid[best], h)

    def held_out(width):
        return np.mean(logsumexp(log_gaussian_kernel_matrix(test, train, width), axis=1) - np.log(len(train)))

    assert held_out(h) > held_out(grid[0]) + 0.05
    assert held_out(h) > held_out(grid[-1]) + 0.05

@pytest.mark.parametrize("periodic", [None, {1: (-np.pi, np.pi), 7: (-2.0, 2.0)}])
def test_a_floored_kernel_cdf_is_the_full_one_with_the_entries_below_the_floor_zeroed(periodic):
    Y = mixture(200, 8, seed=5)
    h = np.linspace(0.1, 0.4, 8)
    full = kernel_cdf_matrix(Y[:60], Y, h, periodic)
    floored = kernel_cdf_matrix(Y[:60], Y, h, periodic, floor=1e-9)
    assert np.array_equal(floored, np.where(full >= 1e-9, full, 0.0))
    assert 0 < np.count_nonzero(floored) < floored.size


def test_kernel_helpers_match_scipy_and_stay_finite_in_the_tails():
    X = np.array([[0.1, -0.2], [3.0, 1.0]])
    C = np.array([[0.0, 0.0], [1.0, 2.0], [-2.0, 0.5]])
    h = np.array([0.5, 2.0])
    expected = stats.norm.pdf(X[:, None, 0], C[None, :, 0], h[0]) * stats.norm.pdf(X[:, None, 1], C[None, :, 1], h[1])
    np.testing.assert_allclose(gaussian_kernel_matrix(X, C, h), expected, rtol=1e-12)
    far = log_gaussian_kernel_matrix(np.array([[100.0, 0.0]]), C, h)
    assert np.all(np.isfinite(far))
    assert far[0, 0] == pytest.approx(stats.norm.logpdf(100.0, 0.0, 0.5) + stats.norm.logpdf(0.0, 0.0, 2.0), rel=1e-12)
    fit = LPDensity(bandwidth=0.2).fit(mixture(60, 1, 10))
    assert np.isfinite(fit.logpdf(np.array([[60.0]])))[0] and fit.pdf(np.array([[60.0]]))[0] == 0.0
    # the wrapped kernel is a density on the period
    grid = np.linspace(0.0, 1.0, 2001)[:, None]
    values = gaussian_kernel_matrix(grid, np.array([[0.05], [0.9]]), [0.4], {0: (0.0, 1.0)})
    np.testing.assert_allclose(np.trapezoid(values, grid[:, 0], axis=0), [1.0, 1.0], atol=1e-6)
    # and does not care on which turn its inputs are given
    shifted = gaussian_kernel_matrix(grid[::100] + 3.0, np.array([[0.05 - 2.0], [0.9]]), [0.4], {0: (0.0, 1.0)})
    np.testing.assert_allclose(shifted, values[::100], rtol=1e-12)


def test_wrap_maps_into_the_half_open_period():
    X = np.array([[np.pi, 1.0], [-np.pi - 0.1, 2.0], [-1e-18, 3.0], [7.0, 4.0]])
    wrapped = wrap_dims(X, {0: (-np.pi, np.pi)})
    np.testing.assert_allclose(wrapped[:, 0], [-np.pi, np.pi - 0.1, 0.0, 7.0 - 2 * np.pi], atol=1e-15)
    np.testing.assert_array_equal(wrapped[:, 1], X[:, 1])
    assert np.all(wrap_dims(np.array([[-1e-17]]), {0: (0.0, 1.0)}) < 1.0)


@pytest.mark.parametrize("X, params, message", [
    (np.array([[0.0], [np.nan], [1.0]]), {}, "NaN or infinite"),
    (np.array([[0.0], [np.inf], [1.0]]), {}, "NaN or infinite"),
    (np.zeros(5), {}, "2-D"),
    (np.zeros((1, 2)), {}, "at least 2 samples"),
    (np.eye(3), {"nu": 0.0}, "nu must be"),
    (np.eye(3), {"nu": 1.5}, "nu must be"),
    (np.eye(3), {"bandwidth": 0.0}, "bandwidth must be positive"),
    (np.eye(3), {"bandwidth": [0.1, -0.1, 0.2]}, "bandwidth must be positive"),
    (np.eye(3), {"bandwidth": [0.1, 0.2]}, "shape (3,)"),
    (np.eye(3), {"bandwidth": "silverman"}, "'cv'"),
    (np.eye(3), {"solver": "simplex"}, "solver must be"),
    (np.eye(3), {"periodic": {5: (0, 1)}}, "periodic dimension 5"),
    (np.eye(3), {"periodic": {0: (1, 0)}}, "low < high"),
    (np.eye(3), {"bandwidth": 5.0, "periodic": {0: (0, 1)}}, "must not exceed its period"),
])
def test_bad_input_raises_and_leaves_nothing_fitted(X, params, message):
    model = LPDensity(**{"bandwidth": 0.3, **params})
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)")):
        model.fit(X)
    assert not hasattr(model, "weights_") and not hasattr(model, "centers_")


def test_evaluation_checks_shape_and_fitting():
    with pytest.raises(ValueError, match="not fitted"):
        LPDensity().pdf(np.zeros((1, 1)))
    fit = LPDensity(bandwidth=0.3).fit(mixture(30, 2, 12))
    with pytest.raises(ValueError, match=r"shape \(n, 2\)"):
        fit.pdf(np.zeros((3, 3)))
    with pytest.raises(ValueError, match="dims must be"):
        fit.marginal([2])
    with pytest.raises(ValueError, match="Generator"):
        fit.sample(3, 42)


#: 27 headings-and-positions of one mode decision (a hexapod demonstration set) on which HiGHS's interior point
#: stops with status "Unknown" at widths (0.02, 0.02, 0.04): the dense solve must still reach the optimum.
IPM_STALLS_ON = np.array([
    [2.902713, -2.689665, 0.043563],
    [3.482739, -2.644032, 0.226557],
    [2.413947, -2.467861, -0.869291],
    [2.636173, -2.644529, -0.558949],
    [2.679252, -2.666446, -0.269809],
    [3.323889, -2.666500, 0.082437],
    [3.334141, -2.698609, 0.052231],
    [2.692580, -2.623157, -0.416099],
    [3.585691, -2.628963, 0.561540],
    [0.510878, -0.524015, 0.018357],
    [2.206697, -2.059113, -1.089401],
    [2.371822, -2.404289, -1.192559],
    [2.711027, -2.661090, -0.221185],
    [3.605687, -2.599916, 0.588862],
    [2.537462, -2.598887, -0.593382],
    [2.576753, -2.628974, -0.368392],
    [3.541029, -2.650766, 0.440953],
    [3.783304, -2.448864, 0.967319],
    [2.460736, -2.506950, -0.850039],
    [3.484073, -2.701898, -0.036821],
    [3.520510, -2.691437, 0.253116],
    [3.555618, -2.670642, 0.477826],
    [2.480428, -2.573468, -0.729181],
    [2.666868, -2.686487, -0.414121],
    [3.346794, -2.767228, -0.041524],
    [3.501579, -2.735095, 0.526836],
    [3.770356, -2.450764, 1.028844],
])


def test_dense_solve_survives_an_interior_point_stall():
    h, periodic = [0.02, 0.02, 0.04], {2: (-np.pi, np.pi)}
    dense = LPDensity(bandwidth=h, nu=1.0, solver="dense", periodic=periodic).fit(IPM_STALLS_ON)
    colgen = LPDensity(bandwidth=h, nu=1.0, solver="colgen", periodic=periodic).fit(IPM_STALLS_ON)
    assert dense.objective_ == pytest.approx(colgen.objective_, rel=1e-6)
    assert dense.weights_.sum() == pytest.approx(1.0, abs=1e-9)

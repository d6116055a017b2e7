"""The filter's truncated kernels (shared/filter/kernels.py) against the exact sums they replace."""

import functools

import numpy as np
import pytest

from shared.filter import ALGORITHM_1, GaussianMeasurement, ParticleFilter
from shared.filter.kernels import (
    TRUNCATION_WIDTHS,
    _component_picks_numba,
    _log_mode_term_numba,
    _log_mode_term_numpy,
    _PackedModeModel,
    _PackedStateModel,
    _pair_log_densities_numba,
    _pair_log_densities_numpy,
)
from shared.models import HybridModel, KernelMixture, ModeModel, StateModel

YAW = (-np.pi, np.pi)
PERIODS = np.array([0.0, 0.0, 2 * np.pi])
H_MODE = np.array([0.05, 0.05, 0.1])


def _wrap(a):
    return np.mod(a + np.pi, 2 * np.pi) - np.pi


def _poses(rng, n):
    """Poses on a 2 m square whose yaw sits within 0.3 rad of ±π: every kernel straddles the wrap."""
    yaw = _wrap(np.pi + rng.uniform(-0.3, 0.3, n))
    return np.column_stack([rng.uniform(0, 2, (n, 2)), yaw])


def random_model(rng, pooling: float) -> HybridModel:
    """3 modes, a kernel mixture of 150 poses per observed pair (some pairs never seen), yaw periodic."""
    modes, periodic = [1, 2, 3], {2: YAW}
    counts = rng.integers(1, 20, (3, 3)).astype(float) * (rng.random((3, 3)) < 0.7)
    np.fill_diagonal(counts, 30.0)
    pairs = {(modes[l], modes[k]): KernelMixture(_poses(rng, 150), rng.dirichlet(np.ones(150)), H_MODE, periodic)
             for l, k in zip(*np.nonzero(counts))}
    state = {}
    for m in modes:
        prev = _poses(rng, 60)
        nxt = np.column_stack([prev[:, :2] + 0.05, _wrap(prev[:, 2] + 0.1)])
        state[m] = KernelMixture(np.hstack([nxt, prev]), rng.dirichlet(np.ones(60)), np.tile(H_MODE, 2),
                                 {2: YAW, 5: YAW})
    return HybridModel.from_parts(state=StateModel(state, 3, periodic, moves="absolute"),
                                  mode=ModeModel(np.array(modes), counts, pairs, 3, pooling=pooling),
                                  periodic=periodic, mode_pooling=pooling)


def _queries(rng, model, n=400):
    """Points near the model's decision poses (their yaw across the ±π wrap) and a few far from all of them."""
    centres = np.concatenate([mix.centers for mix in model.mode.mixtures_.values()])
    near = centres[rng.integers(0, len(centres), n)] + rng.normal(0, [0.08, 0.08, 0.15], (n, 3))
    far = np.column_stack([rng.uniform(5, 6, (5, 2)), rng.uniform(-np.pi, np.pi, 5)])
    X = np.vstack([near, far])
    X[:, 2] = _wrap(X[:, 2])
    return X


@pytest.mark.parametrize("pooling", [0.0, 0.5, 1.0])
def test_truncated_mode_densities_are_within_the_stated_bound(pooling):
    """Each truncated density is below the exact one by at most exp(-R²/2) of a kernel's peak (weights sum to
    1), numba and numpy agree, and the exact path (truncation=None) is the model's own density."""
    rng = np.random.default_rng(3)
    model = random_model(rng, pooling)
    X = _queries(rng, model)
    pairs = [pair for pair, _ in model.mode._pooled_pairs()]
    exact = model.mode.pair_log_densities(pairs, X)
    packed = _PackedModeModel.from_model(model, PERIODS)
    truncated = _pair_log_densities_numba(packed, pairs, X)
    np.testing.assert_allclose(truncated, _pair_log_densities_numpy(packed, pairs, X), rtol=1e-10, atol=1e-10)

    peak = np.prod(1.0 / (np.sqrt(2 * np.pi) * H_MODE))
    bound = np.exp(-TRUNCATION_WIDTHS ** 2 / 2) * peak
    missing = np.exp(exact) - np.exp(truncated)
    assert np.all(missing >= -1e-6 * np.exp(exact)) and np.all(missing <= bound)
    assert np.any(truncated < exact - 1e-6)  # kernels were left out: the bound was put to the test
    # far from every kernel: the exact sums (up to the terms below 1e-9 of the largest that every sum skips)
    np.testing.assert_allclose(truncated[-5:], exact[-5:], atol=1e-6)

    untruncated = _PackedModeModel.from_model(model, PERIODS, truncation=None)
    np.testing.assert_allclose(_pair_log_densities_numba(untruncated, pairs, X), exact, atol=1e-6)

    previous = model.modes_[rng.integers(0, 3, len(X))]
    rule = model.mode.proba(X, previous, functools.partial(_pair_log_densities_numba, packed))
    # normalised over the next modes, the error grows where every density is small (between the kernels)
    np.testing.assert_allclose(rule, model.mode.proba(X, previous), atol=1e-3)
    np.testing.assert_allclose(rule.sum(axis=1), 1.0)


def test_a_window_narrower_than_the_kernels_breaks_the_bound():
    """The bound test above can fail: windows of 1 kernel width leave out far more than exp(-R²/2) of a peak."""
    rng = np.random.default_rng(3)
    model = random_model(rng, 1.0)
    X = _queries(rng, model)
    pairs = [pair for pair, _ in model.mode._pooled_pairs()]
    narrow = _pair_log_densities_numba(_PackedModeModel.from_model(model, PERIODS, truncation=1.0), pairs, X)
    peak = np.prod(1.0 / (np.sqrt(2 * np.pi) * H_MODE))
    missing = np.exp(model.mode.pair_log_densities(pairs, X)) - np.exp(narrow)
    assert np.max(missing) > np.exp(-TRUNCATION_WIDTHS ** 2 / 2) * peak


def test_truncated_mode_term_matches_its_numpy_reference_and_the_bound():
    rng = np.random.default_rng(5)
    model = random_model(rng, 0.0)
    X = _queries(rng, model, 200)
    columns = rng.integers(0, 3, len(X))
    needed = rng.random((len(X), 3)) < 0.7
    packed = _PackedModeModel.from_model(model, PERIODS)
    fast, plain = _log_mode_term_numba(packed, X, columns, needed), _log_mode_term_numpy(packed, X, columns, needed)
    np.testing.assert_allclose(fast, plain, rtol=1e-10, atol=1e-10)
    exact = _log_mode_term_numpy(_PackedModeModel.from_model(model, PERIODS, truncation=None), X, columns, needed)
    assert np.array_equal(np.isfinite(fast), np.isfinite(exact))
    peak = np.prod(1.0 / (np.sqrt(2 * np.pi) * H_MODE))
    finite = np.isfinite(exact)
    assert np.all(np.exp(exact[finite]) - np.exp(fast[finite]) <= np.exp(-TRUNCATION_WIDTHS ** 2 / 2) * peak)


def test_truncated_state_draws_pick_the_exact_components_but_where_a_left_out_kernel_would_matter():
    rng = np.random.default_rng(7)
    model = random_model(rng, 1.0)
    packed = _PackedStateModel.from_model(model, PERIODS)
    X = _queries(rng, model, 2000)[:2000]
    uniforms = rng.random(len(X))
    for column, m in enumerate(model.modes_):
        exact = model.state.component_picks(int(m), X, uniforms)
        np.testing.assert_array_equal(_component_picks_numba(packed, column, None, X, uniforms), exact)
        truncated = _component_picks_numba(packed, column, TRUNCATION_WIDTHS, X, uniforms)
        assert np.mean(truncated == exact) >= 0.995


def test_filters_with_and_without_truncation_decide_alike():
    rng = np.random.default_rng(11)
    model = random_model(rng, 1.0)
    runs = []
    for truncation in (TRUNCATION_WIDTHS, None):
        pf = ParticleFilter(model, GaussianMeasurement(std=[0.02, 0.02, 0.05], periodic={2: YAW}), ALGORITHM_1.replace(n_particles=200, executed_mode="redraw", truncation=truncation), rng=4).reset([1.0, 1.0, 3.1], 1)
        runs.append([pf.step([1.0 + 0.02 * t, 1.0, _wrap(3.1 + 0.05 * t)]).mode for t in range(10)])
    assert runs[0] == runs[1]
    with pytest.raises(ValueError, match="truncation must be None or a positive number"):
        ParticleFilter(model, GaussianMeasurement(), ALGORITHM_1.replace(truncation=0.0)).reset([1.0, 1.0, 3.1], 1)

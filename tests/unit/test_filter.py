"""Particle-filter imitation (§3.3): resampling, measurement model, tracking, majority/help, seeds, backends, CLI."""

import json

import numpy as np
import pytest

from services import cli
from shared.filter import (
    ALGORITHM_1,
    GaussianMeasurement,
    ParticleFilter,
    _log_mode_term_numba,
    _log_mode_term_numpy,
    _log_state_term_numba,
    _log_state_term_numpy,
    _PackedModeModel,
    _PackedStateModel,
    low_variance_indices,
    low_variance_resample,
)
from shared.gait import HELP
from shared.models import HybridModel, KernelMixture, ModeModel, StateModel
from shared.pipe import DEFAULT, FAST, DemonstratorRule, PipeRobot, generate_demonstrations, imitate, preset_setup


@pytest.fixture(scope="module")
def pipe_model():
    demos = generate_demonstrations(rng=np.random.default_rng(0))
    return HybridModel(bandwidth=0.01).fit(demos)


def assembled_model(state_mixtures, counts, mode_mixtures, n_dims, periodic=None):
    """A HybridModel built from given mixtures (the way ``from_bytes`` assembles one), no fitting."""
    modes = np.array(sorted(state_mixtures), dtype=int)
    return HybridModel.from_parts(
        state=StateModel(state_mixtures, n_dims, dict(periodic or {})),
        mode=ModeModel(modes, np.asarray(counts, dtype=float), mode_mixtures, n_dims),
        periodic=periodic,
    )


def constant_mode_model(transition_row):
    """1-D model whose p(m'|x, l) is ``transition_row`` for every x and l, and whose states barely move."""
    K = len(transition_row)
    one = np.ones(1)
    state = {m: KernelMixture(np.zeros((1, 2)), one, np.full(2, 0.01), {}) for m in range(1, K + 1)}
    pairs = {(l, m): KernelMixture(np.zeros((1, 1)), one, np.ones(1), {})
             for l in range(1, K + 1) for m in range(1, K + 1)}
    return assembled_model(state, np.tile(transition_row, (K, 1)), pairs, 1)


def synthetic_periodic_model(rng, n_modes=3, n_components=40):
    """3-D (x, y, yaw) model with a periodic yaw and random mixtures, for comparing the importance backends."""
    periodic = {2: (-np.pi, np.pi)}
    joint_periodic = {2: periodic[2], 5: periodic[2]}
    state, pairs = {}, {}
    for m in range(1, n_modes + 1):
        prev = np.column_stack([rng.uniform(0, 2, (n_components, 2)), rng.uniform(-np.pi, np.pi, n_components)])
        move = np.array([0.1 * m, -0.05 * m, 0.3 * m - 0.6])
        nxt = prev + move + 0.01 * rng.standard_normal(prev.shape)
        nxt[:, 2] = np.mod(nxt[:, 2] + np.pi, 2 * np.pi) - np.pi
        h = np.array([0.05, 0.05, 0.1, 0.3, 0.3, 0.5])
        state[m] = KernelMixture(np.hstack([nxt, prev]), rng.dirichlet(np.ones(n_components)), h, joint_periodic)
        for l in range(1, n_modes + 1):
            centers = np.column_stack([rng.uniform(0, 2, (5, 2)), rng.uniform(-np.pi, np.pi, 5)])
            pairs[(l, m)] = KernelMixture(centers, np.full(5, 0.2), np.array([0.5, 0.5, 1.0]), periodic)
    counts = np.full((n_modes, n_modes), 2.0) + 10.0 * np.eye(n_modes)
    return assembled_model(state, counts, pairs, 3, periodic)


# ------------------------------------------------------------------------------------------------ resampling


def test_low_variance_resampling_hand_worked_example():
    # cumulative weights 0.1 0.3 0.6 1.0; pointers u0 + j/4
    w = [0.1, 0.2, 0.3, 0.4]
    assert low_variance_indices(w, 0.07).tolist() == [0, 2, 2, 3]  # 0.07 0.32 0.57 0.82
    assert low_variance_indices(w, 0.2).tolist() == [1, 2, 3, 3]  # 0.20 0.45 0.70 0.95
    assert low_variance_indices([0.0, 1.0, 0.0], 0.1).tolist() == [1, 1, 1]
    assert low_variance_indices([2.0, 2.0], 0.1).tolist() == [0, 1]  # unnormalised weights are fine
    assert low_variance_indices([2.0, 2.0], 0.0).tolist() == [0, 0]  # u_j = c_l stays at l (while u_j > c_l)


def test_low_variance_resampling_is_unbiased_with_counts_within_one_of_n_w():
    rng = np.random.default_rng(3)
    n = 50
    w = rng.dirichlet(np.full(n, 0.5))
    counts = np.array([np.bincount(low_variance_resample(w, rng), minlength=n) for _ in range(4000)])
    # low variance: every count is floor(N w) or ceil(N w) — a multinomial draw is far from that
    assert np.all(counts >= np.floor(n * w) - 1e-9) and np.all(counts <= np.ceil(n * w) + 1e-9)
    assert np.all(counts.sum(axis=1) == n)
    # unbiased: the mean count is N w (binomial-like std of the mean < 0.5/sqrt(4000) = 0.008)
    np.testing.assert_allclose(counts.mean(axis=0), n * w, atol=0.04)
    multinomial_var = n * w * (1 - w)
    assert np.all(counts.var(axis=0) <= 0.25 + 1e-9) and counts.var(axis=0).sum() < 0.5 * multinomial_var.sum()


def test_low_variance_resampling_rejects_bad_input():
    for bad in ([], [0.0, 0.0], [0.5, -0.1], [np.nan, 1.0]):
        with pytest.raises(ValueError, match="weights"):
            low_variance_indices(bad, 0.0)
    with pytest.raises(ValueError, match="u0"):
        low_variance_indices([0.5, 0.5], 0.5)


# ------------------------------------------------------------------------------------------ measurement model


def test_gaussian_measurement_with_outlier_matches_the_formula():
    meas = GaussianMeasurement()  # the authors': 0.95 N(x, 0.05) + 0.05 N(0, 0.001), variances
    X = np.array([[1.0], [1.03], [2.0]])
    normal = lambda v, mu, var: np.exp(-0.5 * (v - mu) ** 2 / var) / np.sqrt(2 * np.pi * var)
    expected = 0.95 * normal(1.01, X[:, 0], 0.05) + 0.05 * normal(1.01, 0.0, 0.001)
    np.testing.assert_allclose(np.exp(meas.logpdf([1.01], X)), expected, rtol=1e-12)
    # Octave's mvnpdf(0.1, 0, 0.05), the main term of P_measure_model.m
    assert np.exp(GaussianMeasurement(outlier_weight=0.0).logpdf([0.1], [[0.0]]))[0] == pytest.approx(1.6143, abs=1e-4)
    # at z = 0 the outlier term dominates and flattens the likelihood over far-away particles
    flat = meas.logpdf([0.0], np.array([[3.0], [5.0]]))
    assert flat[0] == pytest.approx(flat[1]) and flat[0] == pytest.approx(np.log(0.05 * normal(0, 0, 0.001)))


def test_gaussian_measurement_wraps_periodic_residuals_and_samples_outliers():
    meas = GaussianMeasurement(std=[0.1, 0.2], outlier_weight=0.0, periodic={1: (-np.pi, np.pi)})
    near_seam = meas.logpdf([0.0, np.pi - 0.05], np.array([[0.0, -np.pi + 0.05], [0.0, np.pi - 0.05]]))
    expected = -0.5 * (0.1 / 0.2) ** 2 - np.log(0.1 * 0.2) - np.log(2 * np.pi)
    np.testing.assert_allclose(near_seam, [expected, expected + 0.5 * 0.25], rtol=1e-12)
    rng = np.random.default_rng(0)
    draws = np.array([GaussianMeasurement(std=0.05, outlier_std=0.001).sample([4.0], rng)[0] for _ in range(4000)])
    outliers = np.abs(draws) < 0.01
    assert 0.04 < outliers.mean() < 0.06
    assert abs(draws[~outliers].std() - 0.05) < 0.003 and abs(draws[~outliers].mean() - 4.0) < 0.003


# ---------------------------------------------------------------------------------------------- the filter


def drift_model(step=0.1, h_prev=0.1, h_next=0.02):
    """A known linear-Gaussian system as a kernel model: dense centres with x' = x + step, so that
    p(x'|x) ≈ N(x + step, h_prev² + h_next²) (one mode)."""
    prev = np.linspace(-1.0, 8.0, 300)[:, None]
    joint = np.hstack([prev + step, prev])
    state = {1: KernelMixture(joint, np.full(300, 1 / 300), np.array([h_next, h_prev]), {})}
    pairs = {(1, 1): KernelMixture(np.zeros((1, 1)), np.ones(1), np.ones(1), {})}
    return assembled_model(state, [[1.0]], pairs, 1)


@pytest.mark.parametrize("propagation", ["sample", "importance", "rao-blackwell"])
def test_filter_tracks_a_known_linear_gaussian_system_like_the_kalman_filter(propagation):
    rng = np.random.default_rng(11)
    q, r = 0.1**2 + 0.02**2, 0.2**2  # process and measurement variances
    meas = GaussianMeasurement(std=0.2, outlier_weight=0.0)
    pf = ParticleFilter(drift_model(), meas, ALGORITHM_1.replace(n_particles=300, n_candidates=48, radius=0.6, propagation=propagation, init_spread=0.2), rng=3)
    x = 0.0
    z = x + 0.2 * rng.standard_normal()
    pf.reset([z], 1)
    kf_mean, kf_var = z, r  # Kalman filter with the same prior (the particles start at N(z0, 0.2²))
    pf_err, kf_err, gap, spreads = [], [], [], []
    for t in range(60):
        decision = pf.step([z])
        gain = kf_var / (kf_var + r) if t > 0 else 0.5  # step 0 re-uses z0 exactly like the particle filter
        kf_mean, kf_var = kf_mean + gain * (z - kf_mean), (1 - gain) * kf_var
        pf_err.append(decision.mean[0] - x)
        kf_err.append(kf_mean - x)
        gap.append(decision.mean[0] - kf_mean)
        spreads.append(decision.spread[0] / np.sqrt(kf_var))
        kf_mean, kf_var = kf_mean + 0.1, kf_var + q
        x += 0.1 + np.sqrt(q) * rng.standard_normal()
        z = x + 0.2 * rng.standard_normal()
    rms = lambda e: float(np.sqrt(np.mean(np.square(e))))  # noqa: E731
    assert rms(kf_err) < 0.15  # well below the sensor's 0.2
    if propagation == "importance":
        # Algorithm 3 keeps the argmax candidate: every particle makes the most likely move, the process noise
        # is lost and the cloud is over-confident. It still follows the system, within the sensor's noise.
        assert rms(pf_err) < 0.3 and np.mean(spreads) < 0.6
    else:
        assert rms(pf_err) < 1.1 * rms(kf_err) and rms(gap) < 0.02
        assert 0.8 < np.min(spreads) and np.max(spreads) < 1.25


@pytest.mark.parametrize("propagation, floor", [("sample", 0.95), ("rao-blackwell", 0.95), ("importance", 0.95)])
def test_each_propagation_strategy_imitates_the_pipe_demonstrator(pipe_model, propagation, floor):
    rng = np.random.default_rng(5)
    rule, sensor = DemonstratorRule(), GaussianMeasurement(**preset_setup(DEFAULT).sensor)
    pf = ParticleFilter(pipe_model, GaussianMeasurement(), ALGORITHM_1.replace(n_particles=100, propagation=propagation), rng=5)
    run = imitate(pf, rule, PipeRobot(), sensor, 100, rng)
    assert len(run.modes) == 100 and run.mode_agreement >= floor
    assert run.slowed_at((2.0, 6.0)) == [2.0, 6.0]
    np.testing.assert_allclose(run.probabilities.sum(axis=1), 1.0)


@pytest.mark.parametrize("propagation", ["importance", "rao-blackwell", "sample"])
def test_same_seed_gives_the_same_decisions(pipe_model, propagation):
    def decisions(seed):
        pf = ParticleFilter(pipe_model, GaussianMeasurement(), ALGORITHM_1.replace(n_particles=50, propagation=propagation), rng=seed)
        pf.reset([0.0], FAST)
        zs = 0.25 * np.arange(12)
        return [(d.mode, d.probabilities.tolist(), d.mean.tolist()) for d in map(pf.step, zs[:, None])]

    assert decisions(4) == decisions(4)
    assert decisions(4) != decisions(5)


def test_numba_and_numpy_backends_choose_identical_candidates():
    rng = np.random.default_rng(2)
    model = synthetic_periodic_model(rng)
    packed = _PackedStateModel.from_model(model, np.array([0.0, 0.0, 2 * np.pi]))
    X = np.column_stack([rng.uniform(0, 2, (60, 2)), rng.uniform(-np.pi, np.pi, 60)])
    cand_x = X[:, None, :] + rng.uniform(-0.4, 0.4, (60, 16, 3))
    cand_x[..., 2] = np.mod(cand_x[..., 2] + np.pi, 2 * np.pi) - np.pi
    cand_k = rng.integers(0, 3, (60, 16))
    fast, plain = _log_state_term_numba(packed, X, cand_x, cand_k), _log_state_term_numpy(packed, X, cand_x, cand_k)
    np.testing.assert_allclose(fast, plain, rtol=1e-10, atol=1e-10)
    assert np.array_equal(fast.argmax(axis=1), plain.argmax(axis=1))
    # both equal the model's own density up to the 1e-6 truncation of K1 weights
    exact = model.state.log_density(cand_x.reshape(-1, 3), np.repeat(X, 16, axis=0), model.modes_[cand_k.ravel()])
    np.testing.assert_allclose(plain.ravel(), exact, atol=1e-5)
    # the mode term is log T[l, k] p(x | l, k): log p(k | x, l) up to a constant per particle
    packed_mode = _PackedModeModel.from_model(model, np.array([0.0, 0.0, 2 * np.pi]))
    columns, needed = rng.integers(0, 3, 60), rng.random((60, 3)) < 0.7
    needed[:, 0] = True
    fast, plain = (f(packed_mode, X, columns, needed) for f in (_log_mode_term_numba, _log_mode_term_numpy))
    np.testing.assert_allclose(fast, plain, rtol=1e-10, atol=1e-10)
    assert np.all(np.isneginf(plain[~needed])) and np.all(np.isfinite(plain[needed]))
    offset = plain - model.mode.log_proba(X, model.modes_[columns])
    np.testing.assert_allclose(offset[needed], np.broadcast_to(offset[:, [0]], offset.shape)[needed], atol=1e-8)

    runs = []
    for backend in ("numba", "numpy"):
        pf = ParticleFilter(model, GaussianMeasurement(std=[0.05, 0.05, 0.1]), ALGORITHM_1.replace(n_particles=80, n_candidates=16, propagation="importance", backend=backend), rng=9).reset([1.0, 1.0, 3.1], 1)
        runs.append([pf.step([1.0 + 0.05 * t, 1.0, 3.1 - 0.2 * t]) for t in range(6)] + [pf.particles_.copy()])
    assert [d.mode for d in runs[0][:-1]] == [d.mode for d in runs[1][:-1]]
    np.testing.assert_array_equal(runs[0][-1], runs[1][-1])
    assert np.all((runs[0][-1][:, 2] >= -np.pi) & (runs[0][-1][:, 2] < np.pi))


def test_majority_of_the_propagated_modes_is_chosen():
    model = constant_mode_model([0.1, 0.6, 0.3])
    pf = ParticleFilter(model, GaussianMeasurement(), ALGORITHM_1.replace(n_particles=2000), rng=0).reset([0.0], 1)
    decision = pf.step([0.0])
    assert decision.mode == 2 and not decision.help
    np.testing.assert_allclose(decision.probabilities, [0.1, 0.6, 0.3], atol=0.04)
    assert decision.agreement == pytest.approx(decision.probabilities.max())
    assert decision.modes.tolist() == [1, 2, 3]


@pytest.mark.parametrize("propagation", ["sample", "rao-blackwell"])
def test_help_is_called_below_the_threshold_and_is_terminal(propagation):
    model = constant_mode_model(np.full(5, 0.2))  # no mode can hold 25 % of the particles
    pf = ParticleFilter(model, GaussianMeasurement(), ALGORITHM_1.replace(n_particles=1000, propagation=propagation), rng=1)
    pf.reset([0.0], 3)
    decision = pf.step([0.0])
    assert decision.mode == HELP and decision.help and decision.agreement < 0.25
    particles = pf.particles_.copy()
    assert pf.step([5.0]) is decision and np.array_equal(pf.particles_, particles)  # the task is over
    pf.reset([0.0], 3)  # a reset starts a new task; with the threshold off no help is called
    pf.config = pf.config.replace(help_threshold=0.0)
    pf.reset([0.0], 3)
    assert pf.step([0.0]).mode in (1, 2, 3, 4, 5)


def test_filter_rejects_bad_configuration(pipe_model):
    meas = GaussianMeasurement()
    with pytest.raises(ValueError, match="reset"):
        ParticleFilter(pipe_model, meas, ALGORITHM_1).step([0.0])
    with pytest.raises(ValueError, match="propagation"):
        ParticleFilter(pipe_model, meas, ALGORITHM_1.replace(propagation="magic")).reset([0.0], 1)
    with pytest.raises(ValueError, match="n_particles"):
        ParticleFilter(pipe_model, meas, ALGORITHM_1.replace(n_particles=0)).reset([0.0], 1)
    with pytest.raises(ValueError, match="initial mode"):
        ParticleFilter(pipe_model, meas, ALGORITHM_1).reset([0.0], 7)
    with pytest.raises(ValueError, match="z0"):
        ParticleFilter(pipe_model, meas, ALGORITHM_1).reset([0.0, 1.0], 1)


# ------------------------------------------------------------------------------------------ the pipe command


@pytest.mark.parametrize("seed, points", [(3, "2,6"), (8, "2,6"), (1, "3,7")])
def test_mimic_pipe_json_meets_the_target(tmp_path, capsys, seed, points):
    assert cli.main(["pipe", "--json", "--seed", str(seed), "--points", points, "--out", str(tmp_path)]) == 0
    result = json.loads(capsys.readouterr().out)
    expected_points = [float(p) for p in points.split(",")]
    assert result["mode_agreement"] >= 0.95
    assert result["slowed_at"] == expected_points and result["help_steps"] == 0
    assert set(result["components"]) == {"state/1", "state/2", "mode/1->1", "mode/1->2", "mode/2->1", "mode/2->2"}
    assert result["fit_seconds"] > 0
    assert all((tmp_path / name).stat().st_size > 10_000 for name in
               ("fig2_state_model.png", "fig3_mode_model.png", "fig4_imitation.png"))


def test_mimic_pipe_preset_authors_and_options_on_top(tmp_path, capsys):
    assert cli.main(["pipe", "--json", "--preset", "authors", "--seed", "4", "--out", str(tmp_path)]) == 0
    result = json.loads(capsys.readouterr().out)
    assert (result["preset"], result["propagation"], result["candidate_modes"], result["particles"]) == (
        "authors", "importance", "uniform", 50)
    assert result["bandwidth"] ** 2 == pytest.approx(0.0005)
    assert result["mode_agreement"] >= 0.97 and result["slowed_at"] == [2.0, 6.0]
    argv = ["pipe", "--json", "--preset", "authors", "--particles", "60", "--propagation", "sample", "--steps", "40"]
    assert cli.main([*argv, "--out", str(tmp_path)]) == 0
    result = json.loads(capsys.readouterr().out)
    assert (result["preset"], result["propagation"], result["particles"], result["steps"]) == (
        "authors", "sample", 60, 40)

"""The filter's robustness options (sensor resetting, the executed mode fed back) and its measurement stream: steps
without measurement, late measurements."""

import numpy as np
import pytest

from shared.filter import ALGORITHM_1, GaussianMeasurement, ParticleFilter
from shared.models import HybridModel


def constant_speed_model(speed=0.25, steps=40, seed=0):
    """A 1-D model learned from moves of +speed per step (modes 1 and 2 alternate, moving alike)."""
    rng = np.random.default_rng(seed)
    demos = []
    for _ in range(4):
        x = rng.uniform(0, speed) + speed * np.arange(steps) + rng.normal(0, 0.003, steps)
        demos.append((x[:, None], np.where(np.arange(steps) % 6 < 3, 1, 2)))
    return HybridModel(bandwidth=0.03, nu=0.01).fit(demos)


@pytest.fixture(scope="module")
def model():
    return constant_speed_model()


def track_error(model, injection, true_speed=0.5, steps=15):
    """Final |mean − truth| when the robot moves twice as fast as every demonstrated move."""
    measurement = GaussianMeasurement(std=0.01, outlier_weight=0.0)
    pf = ParticleFilter(model, measurement, ALGORITHM_1.replace(n_particles=200, measurement_injection=injection), rng=3).reset([0.1], 1)
    x = 0.1
    for _ in range(steps):
        decision = pf.step([x])
        x += true_speed
    return abs(decision.mean[0] - (x - true_speed))


def test_injection_keeps_the_filter_on_a_robot_that_left_the_demonstrated_moves(model):
    assert track_error(model, injection=0.0) > 1.0  # the cloud is left behind by 0.25 m per step
    assert track_error(model, injection=0.1) < 0.05


def test_injection_is_seeded_and_validated(model):
    measurement = GaussianMeasurement(std=0.01, outlier_weight=0.0)
    runs = []
    for _ in range(2):
        pf = ParticleFilter(model, measurement, ALGORITHM_1.replace(measurement_injection=0.2), rng=7).reset([0.1], 1)
        runs.append([pf.step([0.1 + 0.3 * t]).probabilities.tolist() for t in range(5)] + [pf.particles_.tolist()])
    assert runs[0] == runs[1]
    with pytest.raises(ValueError, match="measurement_injection"):
        ALGORITHM_1.replace(measurement_injection=1.0)


def test_executed_mode_redraw_gives_every_particle_the_executed_mode(model):
    measurement = GaussianMeasurement(std=0.01, outlier_weight=0.0)
    free = ParticleFilter(model, measurement, ALGORITHM_1.replace(n_particles=400), rng=1).reset([2.0], 1)
    known = ParticleFilter(model, measurement, ALGORITHM_1.replace(n_particles=400, executed_mode="redraw"), rng=1).reset([2.0], 1)
    mixed_seen = False
    for t in range(8):
        z = [2.0 + 0.25 * t]
        decision = known.step(z)
        assert np.all(known.modes_[known.mode_columns_] == decision.mode)
        free.step(z)
        mixed_seen |= len(np.unique(free.mode_columns_)) > 1
    assert mixed_seen  # without the option, particles keep their own sampled modes


def test_executed_mode_relabel_relabels_every_particle_and_keeps_its_move(model):
    measurement = GaussianMeasurement(std=0.01, outlier_weight=0.0)
    free, label, redrawn = (ParticleFilter(model, measurement, ALGORITHM_1.replace(n_particles=400, executed_mode=rule), rng=1)
                            .reset([2.0], 1) for rule in ("ignored", "relabel", "redraw"))
    for t in range(8):  # identical until a step leaves the free filter's particles in both modes
        z = [2.0 + 0.25 * t]
        decision, _, _ = label.step(z), free.step(z), redrawn.step(z)
        if len(np.unique(free.mode_columns_)) > 1:
            break
    assert len(np.unique(free.mode_columns_)) > 1
    assert np.all(label.modes_[label.mode_columns_] == decision.mode)
    np.testing.assert_array_equal(label.particles_, free.particles_)  # every move kept
    assert not np.array_equal(redrawn.particles_, free.particles_)  # "redraw" draws the other mode's moves again
    with pytest.raises(ValueError, match="executed_mode must be one of"):
        ALGORITHM_1.replace(executed_mode="yes")


def test_an_executed_mode_other_than_the_decided_one_relabels_and_moves_every_particle_again(model):
    measurement = GaussianMeasurement(std=0.01, outlier_weight=0.0)
    pf = ParticleFilter(model, measurement, ALGORITHM_1.replace(n_particles=400, executed_mode="redraw"), rng=1).reset([2.0], 1)
    with pytest.raises(ValueError, match="follows a step"):
        pf.execute(2)
    decision = pf.step([2.0])
    other = 2 if decision.mode == 1 else 1
    decided = pf.particles_.copy()
    pf.execute(other)
    assert np.all(pf.modes_[pf.mode_columns_] == other)
    assert np.all(pf.mode_belief_[:, list(pf.modes_).index(other)] == 1.0)
    assert not np.array_equal(pf.particles_, decided)  # every particle drew its move under the executed mode
    with pytest.raises(ValueError, match="mode 7 is not one of the model's modes"):
        pf.execute(7)


@pytest.mark.parametrize("propagation", ["importance", "sample", "rao-blackwell"])
def test_every_propagation_uses_the_pooled_mode_rule(propagation):
    """With mode_pooling = 1 a particle's previous mode cannot matter: filters started in either mode agree."""
    rng = np.random.default_rng(0)
    demos = []
    for _ in range(4):
        x = rng.uniform(0, 0.25) + 0.25 * np.arange(40) + rng.normal(0, 0.003, 40)
        demos.append((x[:, None], np.where((x > 3) & (x < 5), 2, 1)))
    model = HybridModel(bandwidth=0.05, mode_pooling=1.0).fit(demos)
    measurement = GaussianMeasurement(std=0.01, outlier_weight=0.0)
    probabilities = []
    for start_mode in (1, 2):
        pf = ParticleFilter(model, measurement, ALGORITHM_1.replace(n_particles=500, propagation=propagation), rng=4).reset([3.5], start_mode)
        probabilities.append(pf.step([3.5]).probabilities)
    np.testing.assert_allclose(probabilities[0], probabilities[1], atol=0.08)
    assert probabilities[0][1] > 0.8  # inside the slow zone every previous mode says "slow"


def test_steps_without_measurement_predict_only_and_the_belief_spreads(model):
    measurement = GaussianMeasurement(std=0.01, outlier_weight=0.0)
    pf = ParticleFilter(model, measurement, ALGORITHM_1.replace(n_particles=400), rng=5).reset([0.1], 1)
    first = pf.step([0.1])
    spreads, means = [], []
    for _ in range(6):
        decision = pf.step(None)
        spreads.append(decision.spread[0])
        means.append(decision.mean[0])
        assert decision.mode in (1, 2) and abs(decision.probabilities.sum() - 1) < 1e-9
    assert first.spread[0] < spreads[0] < spreads[-1]                 # no correction: the cloud spreads
    np.testing.assert_allclose(np.diff([first.mean[0], *means]), 0.25, atol=0.03)  # and moves with the model


def late_tracking_error(model, lag: int, declared_lag: int, steps=20, seed=2) -> float:
    """Mean |estimate − truth| when every measurement arrives ``lag`` steps late and the filter is told it is
    ``declared_lag`` steps late; the robot's speed varies, so a stale reading misleads a filter that takes it
    for current."""
    rng = np.random.default_rng(seed)
    measurement = GaussianMeasurement(std=0.005, outlier_weight=0.0)
    pf = ParticleFilter(model, measurement, ALGORITHM_1.replace(n_particles=400, max_measurement_lag=3), rng=seed).reset([0.1], 1)
    truth = [0.1]
    errors = []
    for t in range(steps):
        z = [truth[t - lag]] if t >= lag else None
        decision = pf.step(z, lag=declared_lag if z is not None else 0)
        errors.append(abs(decision.mean[0] - truth[t]))
        truth.append(truth[-1] + 0.25 + rng.normal(0, 0.02))
    return float(np.mean(errors[lag + 2:]))


def test_a_late_measurement_corrects_the_state_it_was_taken_at(model):
    aware = late_tracking_error(model, lag=2, declared_lag=2)
    naive = late_tracking_error(model, lag=2, declared_lag=0)
    assert aware < 0.06 and naive > 0.4  # taken for current, a 2-step-old reading puts the estimate 0.5 m back


def test_a_lag_beyond_the_history_is_refused(model):
    pf = ParticleFilter(model, GaussianMeasurement(std=0.01), ALGORITHM_1.replace(max_measurement_lag=1), rng=0).reset([0.1], 1)
    with pytest.raises(ValueError, match="lag must be an integer in \\[0, max_measurement_lag=1\\]"):
        pf.step([0.1], lag=2)
    with pytest.raises(ValueError, match="max_measurement_lag"):
        ParticleFilter(model, GaussianMeasurement(std=0.01), ALGORITHM_1.replace(max_measurement_lag=-1)).reset([0.1], 1)

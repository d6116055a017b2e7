"""The filter's two robustness options: sensor resetting (measurement_injection) and known_commands."""

import numpy as np
import pytest

from shared.filter import GaussianMeasurement, ParticleFilter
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
    pf = ParticleFilter(model, measurement, n_particles=200, measurement_injection=injection, rng=3).reset([0.1], 1)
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
        pf = ParticleFilter(model, measurement, measurement_injection=0.2, rng=7).reset([0.1], 1)
        runs.append([pf.step([0.1 + 0.3 * t]).probabilities.tolist() for t in range(5)] + [pf.particles_.tolist()])
    assert runs[0] == runs[1]
    with pytest.raises(ValueError, match="measurement_injection"):
        ParticleFilter(model, measurement, measurement_injection=1.0).reset([0.1], 1)


def test_known_commands_relabel_every_particle_with_the_executed_mode(model):
    measurement = GaussianMeasurement(std=0.01, outlier_weight=0.0)
    free = ParticleFilter(model, measurement, n_particles=400, rng=1).reset([2.0], 1)
    known = ParticleFilter(model, measurement, n_particles=400, known_commands=True, rng=1).reset([2.0], 1)
    mixed_seen = False
    for t in range(8):
        z = [2.0 + 0.25 * t]
        decision = known.step(z)
        assert np.all(known.modes_[known.mode_columns_] == decision.mode)
        free.step(z)
        mixed_seen |= len(np.unique(free.mode_columns_)) > 1
    assert mixed_seen  # without the option, particles keep their own sampled modes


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
        pf = ParticleFilter(model, measurement, n_particles=500, propagation=propagation, rng=4).reset([3.5], start_mode)
        probabilities.append(pf.step([3.5]).probabilities)
    np.testing.assert_allclose(probabilities[0], probabilities[1], atol=0.08)
    assert probabilities[0][1] > 0.8  # inside the slow zone every previous mode says "slow"

"""The propagation strategies as classes: the registry, what one propagation returns, and their validation."""

import numpy as np
import pytest

from shared.filter import (
    ALGORITHM_1,
    CANDIDATE_MODES,
    PROPAGATIONS,
    PROPOSALS,
    GaussianMeasurement,
    ImportanceProposal,
    ParticleFilter,
    RaoBlackwellProposal,
    SampleProposal,
)
from shared.models import HybridModel
from shared.pipe import FAST, generate_demonstrations


@pytest.fixture(scope="module")
def pipe_model():
    return HybridModel(bandwidth=0.01).fit(generate_demonstrations(n_demos=4, rng=np.random.default_rng(0)))


def test_the_registry_names_one_class_per_propagation():
    assert PROPAGATIONS == ("importance", "sample", "rao-blackwell")
    assert PROPOSALS == {"importance": ImportanceProposal, "sample": SampleProposal,
                         "rao-blackwell": RaoBlackwellProposal}


@pytest.mark.parametrize("propagation", PROPAGATIONS)
def test_reset_binds_the_named_proposal_to_the_filter_stream(pipe_model, propagation):
    pf = ParticleFilter(pipe_model, GaussianMeasurement(), ALGORITHM_1.replace(n_particles=60, propagation=propagation), rng=2)
    pf.reset([0.5], FAST)
    proposal = pf.proposal_
    assert type(proposal) is PROPOSALS[propagation] and proposal.rng is pf.rng_

    n, K = len(pf.particles_), len(pf.modes_)
    moved = proposal.propagate(pf.particles_, pf.mode_columns_, pf.mode_belief_, np.arange(n))
    assert moved.particles.shape == (n, 1) and moved.columns.shape == (n,) and moved.columns.dtype == np.int64
    assert moved.belief.shape == (n, K) and np.allclose(moved.belief.sum(axis=1), 1.0)
    assert moved.probabilities.shape == (K,) and moved.probabilities.sum() == pytest.approx(1.0)
    if propagation != "rao-blackwell":  # sampled modes: point-mass beliefs, Eq. 6 is the share per mode
        np.testing.assert_array_equal(moved.belief, np.eye(K)[moved.columns])
        np.testing.assert_allclose(moved.probabilities, np.bincount(moved.columns, minlength=K) / n)


def test_importance_proposal_validates_its_radius_and_defaults_to_the_model_reach(pipe_model):
    pf = ParticleFilter(pipe_model, GaussianMeasurement(), ALGORITHM_1.replace(propagation="importance"), rng=0).reset([0.0], FAST)
    assert pf.proposal_.radius.shape == (1,) and 0.25 < pf.proposal_.radius[0] < 1.0  # a fast move is 0.25
    with pytest.raises(ValueError, match="radius must be None or positive and finite"):
        ParticleFilter(pipe_model, GaussianMeasurement(), ALGORITHM_1.replace(propagation="importance", radius=-1.0)).reset([0.0], FAST)


@pytest.mark.parametrize("candidate_modes", CANDIDATE_MODES)
def test_candidate_modes_are_drawn_uniformly_or_from_the_transition_matrix(pipe_model, candidate_modes):
    pf = ParticleFilter(pipe_model, GaussianMeasurement(), ALGORITHM_1.replace(n_particles=4000, propagation="importance", candidate_modes=candidate_modes), rng=0).reset([0.5], FAST)
    drawn = pf.proposal_.draw_modes(pf.mode_columns_)
    assert drawn.shape == (4000, pf.config.n_candidates) and drawn.dtype == np.int64
    shares = np.bincount(drawn.ravel(), minlength=2) / drawn.size
    row = pipe_model.mode.transition_[0]  # from the fast mode: T[fast, fast] ≈ 0.95
    np.testing.assert_allclose(shares, [0.5, 0.5] if candidate_modes == "uniform" else row, atol=0.005)


def test_importance_proposal_refuses_unknown_candidate_modes(pipe_model):
    with pytest.raises(ValueError, match=r"candidate_modes must be one of \('uniform', 'transition'\)"):
        ParticleFilter(pipe_model, GaussianMeasurement(), ALGORITHM_1.replace(propagation="importance", candidate_modes="T")).reset([0.0], 1)

"""Particle-filter imitation (paper §3.3, Algorithms 1–3): track the state, predict the next mode, call for help.

    from shared.filter import ParticleFilter, GaussianMeasurement
    pf = ParticleFilter(model, GaussianMeasurement(std=0.05), FilterConfig(n_particles=200), rng=0)
    pf.reset(z0, m0)                 # particles around the first observation, all in the known mode m0
    decision = pf.step(z)            # decision.mode: the command to execute now (-1: call for help)

Time convention (that of ``shared.models``): a particle ``(x, m)`` is "at x, having arrived under mode m".
``reset(z0, m0)`` spreads the prior around ``z0`` in mode ``m0`` (the mode the robot arrived under, C[-1]).
Step t consumes ``z_t``, the measurement of the current pose x_t (so the first step after ``reset`` is given
``z_0`` again, or a fresh reading of the same pose), and

1. corrects and resamples (Algorithms 1–2): ``w ∝ p(z_t | x_t^i)``, low-variance resampling;
2. propagates every particle: ``m' ~ p(m' | x_t^i, m^i)`` (the decision at x_t) and ``x' ~ p(x' | x_t^i, m')``
   (the move that decision drives); the particles then hold the predicted ``p(X_{t+1}, M | I_t)``;
3. returns the majority of the propagated modes ``m'``: the command C[t] to execute at x_t, which drives
   x_t -> x_{t+1}. Counting the *propagated* modes is Eq. 6; counting the corrected ones would lag a step.

When fewer than ``help_threshold`` of the particles agree (paper §5.2: 25 %), the decision is ``-1`` (call
for help). That ends the task (Eq. 2: no mode is admissible after ∅): every later ``step`` returns the same
help decision without touching the particles, until ``reset``.

Propagation strategies (``FilterConfig(propagation=...)``), one class each in ``proposals``:

* ``"sample"`` (default, ``SampleProposal``) — exact draws of m' and then of x';
* ``"importance"`` (``ImportanceProposal``) — Algorithm 3: the argmax of N_q candidates per particle, candidate
  modes drawn uniformly (the authors' code) or from p(m_{t+1} | m_t) (the paper's text), ``candidate_modes=``;
* ``"rao-blackwell"`` (``RaoBlackwellProposal``) — the mode marginalised exactly per particle, the state sampled.

Modules, one concept each:

* ``config`` — ``FilterConfig``, every setting of the filter with its default and check, and ``ALGORITHM_1``;
* ``resampling`` — low-variance resampling (Algorithm 2);
* ``measurement`` — ``GaussianMeasurement``, the measurement model p(z | x);
* ``kernels`` — the model's mixtures packed in flat arrays and the importance terms (numpy and numba);
* ``proposals`` — the propagation strategies and their registry ``PROPOSALS``;
* ``particle_filter`` — ``ParticleFilter`` (Algorithm 1) and ``Decision``;

wrapping and nearest images on periodic dimensions are ``shared.periodic``'s, as everywhere else.
"""

from shared.filter.kernels import (
    BACKENDS,
    K1_RELATIVE_CUT,
    TRUNCATION_WIDTHS,
    _log_mode_term_numba,
    _log_mode_term_numpy,
    _log_state_term_numba,
    _log_state_term_numpy,
    _PackedModeModel,
    _PackedStateModel,
)
from shared.filter.config import ALGORITHM_1, EXECUTED_MODE_RULES, FilterConfig
from shared.filter.measurement import GaussianMeasurement
from shared.filter.particle_filter import Decision, ParticleFilter
from shared.filter.proposals import (
    CANDIDATE_MODES,
    PROPAGATIONS,
    PROPOSALS,
    ImportanceProposal,
    Propagation,
    Proposal,
    RaoBlackwellProposal,
    SampleProposal,
)
from shared.filter.resampling import low_variance_indices, low_variance_resample

# the underscored names are the importance kernels' internals, exported for their tests and bench/filter.py
__all__ = [
    "ALGORITHM_1",
    "EXECUTED_MODE_RULES",
    "FilterConfig",
    "BACKENDS",
    "CANDIDATE_MODES",
    "K1_RELATIVE_CUT",
    "PROPAGATIONS",
    "PROPOSALS",
    "Decision",
    "GaussianMeasurement",
    "ImportanceProposal",
    "ParticleFilter",
    "Propagation",
    "Proposal",
    "RaoBlackwellProposal",
    "SampleProposal",
    "TRUNCATION_WIDTHS",
    "_PackedModeModel",
    "_PackedStateModel",
    "_log_mode_term_numba",
    "_log_mode_term_numpy",
    "_log_state_term_numba",
    "_log_state_term_numpy",
    "low_variance_indices",
    "low_variance_resample",
]

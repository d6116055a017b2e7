"""Propagation strategies of the filter's prediction step (``ParticleFilter(propagation=...)``), one class each.

    from shared.filter.proposals import PROPOSALS
    proposal = PROPOSALS["sample"](model, rng, periods, lows, FilterConfig())   # ParticleFilter.reset does this
    moved = proposal.propagate(X, columns, belief, parents)    # the resampled particles, one step ahead
    moved.particles, moved.columns, moved.belief, moved.probabilities

A particle ``(x, m)`` is at x, having arrived under mode m. ``propagate`` takes the resampled particles at x_t
and returns them at x_{t+1}: the mode m' each decided at x_t (its ``columns``, indices into ``model.modes_``),
its belief over that mode and the predicted ``p(M = m' | I_t)`` (Eq. 6) that the filter's decision is the
majority of. Every strategy draws from the filter's own generator, so a seed fixes the decisions.
"""

from __future__ import annotations

import functools
from abc import ABC, abstractmethod
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from shared.filter.kernels import (
    _log_mode_term_numba,
    _log_mode_term_numpy,
    _log_state_term_numba,
    _log_state_term_numpy,
    _PackedModeModel,
    _PackedStateModel,
    _component_picks_numba,
    _pair_log_densities_numba,
    _pair_log_densities_numpy,
)
from shared.periodic import min_image, wrap

if TYPE_CHECKING:  # the config module reads this one's registry
    from shared.filter.config import FilterConfig

#: how ``ImportanceProposal`` draws candidate modes: uniformly over the modes (the authors' code), or from
#: T[m, ·] = p(m_{t+1} | m_t) (the paper's text, Algorithm 3 line 2)
CANDIDATE_MODES = ("uniform", "transition")


class Propagation(NamedTuple):
    """The particles one step ahead."""

    particles: np.ndarray  # (Np, d) x_{t+1}
    columns: np.ndarray  # (Np,) column (into model.modes_) of the mode each particle moved under, int64
    belief: np.ndarray  # (Np, K) each particle's distribution over that mode (a point mass when sampled)
    probabilities: np.ndarray  # (K,) predicted p(M = m | I_t), Eq. 6


def _categorical(P: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Column index drawn from each row of P (n, K) (rows need not be normalised) with uniforms u (n,)."""
    cumulative = np.cumsum(P, axis=1)
    picks = (cumulative < u[:, None] * cumulative[:, -1:]).sum(axis=1)
    return np.minimum(picks, P.shape[1] - 1)


def _sampled(particles: np.ndarray, columns: np.ndarray, n_modes: int) -> Propagation:
    """A propagation whose modes were drawn: point-mass beliefs, Eq. 6 as the share of particles per mode."""
    shares = np.bincount(columns, minlength=n_modes) / len(columns)
    return Propagation(particles, columns, np.eye(n_modes)[columns], shares)


class Proposal(ABC):
    """One propagation strategy, bound at ``ParticleFilter.reset`` to a fitted model, its generator, the
    state's periodic dimensions (periods, lows: (d,) each, period 0 = not periodic) and the settings. Every
    strategy takes the same arguments, so that ``PROPOSALS`` can build any of them, and keeps what it uses.
    Every strategy evaluates ``p(m'|x, m)`` through ``mode_log_proba`` and draws from p(x'|x, m) through
    ``sample_states``: the model's rules on its packed, truncated kernels (``settings.truncation``)."""

    def __init__(self, model, rng: np.random.Generator, periods: np.ndarray, lows: np.ndarray,
                 settings: FilterConfig):
        self.model = model
        self.rng = rng
        self.modes = np.asarray(model.modes_, dtype=int)
        self.packed_mode = _PackedModeModel.from_model(model, periods, settings.truncation)
        pair_log_densities = _pair_log_densities_numba if settings.backend == "numba" else _pair_log_densities_numpy
        self.pair_log_densities = functools.partial(pair_log_densities, self.packed_mode)
        self.packed_state = _PackedStateModel.from_model(model, periods)
        self.component_picks = None  # the model's own draws, exact
        if settings.backend == "numba":
            column = {int(m): k for k, m in enumerate(self.modes)}
            self.component_picks = lambda m, X, uniforms: _component_picks_numba(
                self.packed_state, column[m], settings.truncation, X, uniforms)

    def mode_log_proba(self, X: np.ndarray, columns: np.ndarray) -> np.ndarray:
        """(n, K) ``log p(m'|x, m)`` for states X (n, d) that arrived under the mode columns ``columns``."""
        return self.model.mode.log_proba(X, self.modes[columns], self.pair_log_densities)

    def sample_states(self, X: np.ndarray, columns: np.ndarray) -> np.ndarray:
        """(n, d) x' drawn from p(x'|x, m) for states X (n, d) and the mode columns ``columns`` (n,)."""
        return np.asarray(self.model.state.sample(X, self.modes[columns], self.rng, self.component_picks), dtype=float)

    @abstractmethod
    def propagate(self, X: np.ndarray, columns: np.ndarray, belief: np.ndarray, parents: np.ndarray) -> Propagation:
        """Move the resampled particles: states X (Np, d), mode columns (Np,), beliefs (Np, K); ``parents``
        (Np,) is the particle each row was resampled from (copies are adjacent and can share work)."""


class SampleProposal(Proposal):
    """Exact draws (the default): m' from p(m'|x, m), then x' from the mixture p(x'|x, m') (``StateModel.sample``).

    No tuning radius and no candidate budget.
    """

    def propagate(self, X, columns, belief, parents) -> Propagation:
        P = np.exp(self.mode_log_proba(X, columns))
        next_columns = _categorical(P, self.rng.random(len(X)))
        X_next = self.sample_states(X, next_columns)
        return _sampled(X_next, next_columns.astype(np.int64), len(self.modes))


class ImportanceProposal(Proposal):
    """Algorithm 3: per particle, N_q candidate states uniform in the ball B_η(x) (periodic dims wrapped) paired
    with N_q candidate modes, importance ``p(m̃|x, m)·p(x̃|x, m̃)``, keep the argmax.

    Candidate modes are drawn as ``candidate_modes`` says: "uniform" over the modes, as the authors' code does
    (map_mode1.m), or "transition", from T[m, ·] as the paper's text says. Drawn from T, a mode switch is
    penalised twice (in the draw and in the score), so few candidates of the rare next mode are drawn and the
    particles switch late; drawn uniformly, T enters once, through the score.

    Evaluated in the log domain, so the argmax stays meaningful when no candidate lands inside a narrow peak;
    p(m̃|x, m) is taken as its numerator ``T[m, m̃]·p(x | m, m̃)`` from the mode model's mixtures (the
    normaliser is the same for all candidates of a particle, so the argmax is that of the normalised mode
    model). The "numba" and "numpy" backends choose identical candidates. Keeping the argmax makes every
    particle take its most likely move, so the cloud loses the process noise and is over-confident.
    """

    def __init__(self, model, rng, periods, lows, settings: FilterConfig):
        super().__init__(model, rng, periods, lows, settings)
        self.periods, self.lows = periods, lows
        self.n_candidates = int(settings.n_candidates)
        self.backend = settings.backend
        if settings.candidate_modes not in CANDIDATE_MODES:
            raise ValueError(f"candidate_modes must be one of {CANDIDATE_MODES}, got {settings.candidate_modes!r}")
        self.uniform_modes = settings.candidate_modes == "uniform"
        radius = default_radius(model, periods) if settings.radius is None else settings.radius
        self.radius = np.broadcast_to(np.asarray(radius, dtype=float), (len(periods),)).copy()
        if not np.all(np.isfinite(self.radius) & (self.radius > 0)):
            raise ValueError(f"radius must be positive and finite, got {self.radius.tolist()}")
        self.transition_table = None if self.uniform_modes else candidate_mode_table(model)
        self.pooled = getattr(model.mode, "pooling_", 0.0) > 0  # the mode term knows the unpooled rule only

    def propagate(self, X, columns, belief, parents) -> Propagation:
        n, q, d, K = len(X), self.n_candidates, X.shape[1], len(self.modes)
        # Uniform in the (per-dimension scaled) ball: Gaussian direction, radius ∝ u^(1/d).
        direction = self.rng.standard_normal((n, q, d))
        direction /= np.linalg.norm(direction, axis=2, keepdims=True)
        radius = self.rng.random((n, q, 1)) ** (1.0 / d)
        cand_x = wrap(X[:, None, :] + self.radius * radius * direction, self.periods, self.lows)
        cand_k = self.draw_modes(columns)

        rows = np.arange(n)
        needed = np.zeros((n, K), dtype=bool)
        needed[rows[:, None], cand_k] = True
        at = self.model.state.relative(cand_x, X[:, None, :])  # where K2 is evaluated for each candidate
        if self.backend == "numba":
            log_state = _log_state_term_numba(self.packed_state, X, at, cand_k, parents)
        else:
            log_state = _log_state_term_numpy(self.packed_state, X, at, cand_k)
        if self.pooled:
            log_mode = np.full((n, K), -np.inf)
            unseen = rows
        elif self.backend == "numba":
            log_mode = _log_mode_term_numba(self.packed_mode, X, columns, needed, parents)
            unseen = np.flatnonzero(~self.packed_mode.seen[columns])
        else:
            log_mode = _log_mode_term_numpy(self.packed_mode, X, columns, needed)
            unseen = np.flatnonzero(~self.packed_mode.seen[columns])
        if unseen.size:
            log_mode[unseen] = self.mode_log_proba(X[unseen], columns[unseen])
        best = np.argmax(np.take_along_axis(log_mode, cand_k, axis=1) + log_state, axis=1)
        return _sampled(cand_x[rows, best], cand_k[rows, best], K)

    def draw_modes(self, columns: np.ndarray) -> np.ndarray:
        """(n, N_q) candidate mode columns for particles in mode columns ``columns`` (n,)."""
        n, q, K = len(columns), self.n_candidates, len(self.modes)
        if self.uniform_modes:
            return self.rng.integers(K, size=(n, q), dtype=np.int64)
        cum = self.transition_table[columns]  # (n, K)
        cand_k = (cum[:, None, :] < self.rng.random((n, q, 1))).sum(axis=2).astype(np.int64)
        return np.minimum(cand_k, K - 1, out=cand_k)


class RaoBlackwellProposal(Proposal):
    """Each particle keeps a distribution α over the mode it arrived under instead of a sampled mode.

    The predicted next-mode distribution ``β(m') = Σ_m α(m) p(m'|x, m)`` is exact per particle, Eq. 6 is the
    particles' average of β, the state moves by x' ~ Σ β(m') p(x'|x, m') and α is updated by Bayes with the
    move: ``α'(m') ∝ β(m') p(x'|x, m')``. The discrete mode is marginalised exactly given each particle's
    state path; only the state is sampled.
    """

    def __init__(self, model, rng, periods, lows, settings: FilterConfig):
        super().__init__(model, rng, periods, lows, settings)
        self.with_state = {int(m) for m in model.state.modes_}

    def propagate(self, X, columns, belief, parents) -> Propagation:
        n, K = belief.shape
        beta = np.zeros((n, K))
        for l in np.flatnonzero(belief.sum(axis=0) > 0):
            beta += belief[:, [l]] * np.exp(self.mode_log_proba(X, np.full(n, l)))
        next_columns = _categorical(beta, self.rng.random(n))
        X_next = self.sample_states(X, next_columns)
        likelihood = np.zeros((n, K))
        for k, m in enumerate(self.modes):
            if int(m) in self.with_state and np.any(beta[:, k] > 0):
                likelihood[:, k] = self.model.state.density(X_next, X, int(m))
        posterior = beta * likelihood
        total = posterior.sum(axis=1, keepdims=True)
        fallback = np.eye(K)[next_columns]  # the move's own mode when every density underflowed
        alpha = np.where(total > 0, posterior / np.where(total > 0, total, 1.0), fallback)
        return Propagation(X_next, next_columns.astype(np.int64), alpha, beta.mean(axis=0))


#: ``propagation=`` name -> strategy
PROPOSALS: dict[str, type[Proposal]] = {
    "importance": ImportanceProposal,
    "sample": SampleProposal,
    "rao-blackwell": RaoBlackwellProposal,
}
PROPAGATIONS = tuple(PROPOSALS)


def default_radius(model, periods: np.ndarray) -> np.ndarray:
    """Per-dimension η covering every move stored in the state model (centre x -> centre x') + 3 widths."""
    reach = np.zeros(len(periods))
    for m in model.state.modes_:
        comp = model.state.components(int(m))
        move = min_image(np.asarray(comp["next"]) - np.asarray(comp["prev"]), periods)
        reach = np.maximum(reach, np.abs(move).max(axis=0) + 3.0 * np.asarray(comp["h_next"]))
    return reach


def candidate_mode_table(model) -> np.ndarray:
    """Cumulative rows of T for drawing candidate modes; a row never seen in the data uses T's mean row,
    and the mode model's pooling mixes in the overall next-mode frequencies."""
    T = np.asarray(model.mode.transition_, dtype=float)
    seen = T.sum(axis=1) > 0
    table = np.where(seen[:, None], T, T[seen].mean(axis=0))
    pooling = getattr(model.mode, "pooling_", 0.0)
    if pooling > 0:  # the pooled rule's prior over next modes is their overall frequency
        counts = np.asarray(model.mode.counts_, dtype=float).sum(axis=0)
        table = (1.0 - pooling) * table + pooling * counts / counts.sum()
    table = table / table.sum(axis=1, keepdims=True)
    cumulative = np.cumsum(table, axis=1)
    cumulative[:, -1] = 1.0
    return cumulative

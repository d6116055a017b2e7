"""The particle filter with mode prediction (Algorithm 1) and what one of its steps decides.

    from shared.filter import ParticleFilter, GaussianMeasurement
    pf = ParticleFilter(model, GaussianMeasurement(std=0.05), FilterConfig(n_particles=200), rng=0)
    pf.reset(z0, m0)                 # particles around the first observation, all in the known mode m0
    decision = pf.step(z)            # Decision: decision.mode is the command for now (-1: call for help)
    decision = pf.step(None)         # a step without measurement: prediction only
    decision = pf.step(z, lag=2)     # a late measurement, of the pose two steps ago (max_measurement_lag >= 2)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import logsumexp

from shared.filter.config import FilterConfig
from shared.filter.proposals import PROPOSALS
from shared.filter.resampling import low_variance_resample
from shared.gait import HELP
from shared.periodic import circular_moments, period_table, wrap


@dataclass(frozen=True)
class Decision:
    """What one filter step decided.

    mode          -- command to execute at the current pose (C[t]); -1 = call for help (terminal)
    probabilities -- (K,) predicted p(M = m | I_t) for the model's modes (Eq. 6), in ``modes`` order
    modes         -- (K,) mode labels of the columns of ``probabilities``
    agreement     -- share of the particles (rao-blackwell: of the probability) held by the most likely mode
    help          -- True when the agreement fell below the help threshold
    mean, spread  -- (d,) posterior mean and standard deviation of the current state x_t (after correction;
                     circular mean and circular std on periodic dims)
    """

    mode: int
    probabilities: np.ndarray
    modes: np.ndarray
    agreement: float
    help: bool
    mean: np.ndarray
    spread: np.ndarray


class ParticleFilter:
    """Particle filter with mode prediction (Algorithm 1) over a fitted ``HybridModel``.

    model             -- fitted HybridModel (or an object with the same ``state``/``mode``/``modes_``/``n_dims_``)
    measurement_model -- object with ``logpdf(z, X) -> (Np,)``, e.g. ``GaussianMeasurement``
    config            -- ``FilterConfig``, every setting of the filter (shared/filter/config.py)
    rng               -- seed or numpy Generator; the same seed gives the same decisions

    State set by ``reset``: ``particles_`` (N_p, d); ``mode_columns_`` (N_p,), each particle's mode as a
    column of ``modes_``, and ``mode_belief_`` (N_p, K), its distribution over that mode; ``proposal_``, the
    propagation strategy; ``rng_``, the generator that every draw comes from.
    """

    def __init__(self, model, measurement_model, config: FilterConfig = FilterConfig(), rng=None):
        if not isinstance(config, FilterConfig):
            raise ValueError(f"config must be a FilterConfig, got {type(config).__name__}")
        self.model = model
        self.measurement_model = measurement_model
        self.config = config
        self.rng = rng

    # ------------------------------------------------------------------ set-up
    def _validate(self) -> None:
        if self.config.measurement_injection > 0 and getattr(self.measurement_model, "std", None) is None:
            raise ValueError("measurement_injection needs a measurement model with a 'std' to draw around z")
        if not hasattr(self.model, "state") or not hasattr(self.model, "modes_"):
            raise ValueError("model must be a fitted HybridModel (no 'state'/'modes_' attributes found)")

    def reset(self, z0, m0: int) -> ParticleFilter:
        """Spread N_p particles around the first observation z0, all in the known mode m0 (C[-1])."""
        self._validate()
        self.n_dims_ = int(self.model.n_dims_)
        self.modes_ = np.asarray(self.model.modes_, dtype=int)
        self._index = {int(m): k for k, m in enumerate(self.modes_)}
        if int(m0) not in self._index:
            raise ValueError(f"initial mode {m0} is not one of the model's modes {self.modes_.tolist()}")
        z0 = np.asarray(z0, dtype=float).reshape(-1)
        if z0.shape != (self.n_dims_,) or not np.all(np.isfinite(z0)):
            raise ValueError(f"z0 must be {self.n_dims_} finite numbers, got {z0.tolist()}")
        periodic = getattr(self.model, "periodic_", None)
        self._periods, self._lows = period_table(periodic, self.n_dims_)
        config = self.config
        spread = config.init_spread if config.init_spread is not None else getattr(self.measurement_model, "std", None)
        if spread is None:
            raise ValueError("init_spread is None and the measurement model has no 'std' to spread the prior with")
        spread = np.broadcast_to(np.asarray(spread, dtype=float), (self.n_dims_,))
        if not np.all(np.isfinite(spread) & (spread >= 0)):
            raise ValueError(f"init_spread must be non-negative and finite, got {spread.tolist()}")

        self.rng_ = np.random.default_rng(self.rng)
        n = config.n_particles
        self.particles_ = wrap(z0 + spread * self.rng_.standard_normal((n, self.n_dims_)), self._periods, self._lows)
        self.mode_columns_ = np.full(n, self._index[int(m0)], dtype=np.int64)
        self.mode_belief_ = np.zeros((n, len(self.modes_)))  # each particle's α over the mode it arrived under
        self.mode_belief_[:, self._index[int(m0)]] = 1.0
        #: history_[j]: each particle's ancestor's state j + 1 steps ago, for late measurements
        self.history_ = np.empty((0, n, self.n_dims_))
        self.t_ = 0
        self.done_: Decision | None = None
        self.corrected_: np.ndarray | None = None  # the last step's resampled states before they moved
        self.proposal_ = PROPOSALS[config.propagation](self.model, self.rng_, self._periods, self._lows, config)
        return self

    # -------------------------------------------------------------------- step
    def step(self, z, lag: int = 0) -> Decision:
        """Consume the measurement of step t and return the command C[t] for the current pose: ``z`` of the
        current pose (``lag`` 0), of the pose ``lag`` steps ago (a late measurement), or None when this step has
        none: then Algorithm 1 skips the correction and the particles only move by the model (the belief
        spreads as it should)."""
        if not hasattr(self, "particles_"):
            raise ValueError("call reset(z0, m0) before step(z)")
        if self.done_ is not None:
            return self.done_
        config = self.config
        if isinstance(lag, bool) or not isinstance(lag, (int, np.integer)) or not 0 <= lag <= config.max_measurement_lag:
            raise ValueError(f"lag must be an integer in [0, max_measurement_lag={config.max_measurement_lag}], got {lag!r}")
        if z is None or lag > self.t_:  # no measurement, or one older than the episode
            w = np.full(len(self.particles_), 1.0 / len(self.particles_))
            mean, spread = self._moments(self.particles_, w)
            keep = np.arange(len(self.particles_))
        else:
            if config.measurement_injection > 0 and lag == 0:  # redraw around a measurement of where it is now
                self._inject_around(z)
            measured = self.particles_ if lag == 0 else self.history_[lag - 1]
            log_w = self.measurement_model.logpdf(z, measured)
            if log_w.shape != (len(self.particles_),) or not np.all(np.isfinite(log_w) | (log_w == -np.inf)):
                raise ValueError("measurement model must return one finite log-likelihood (or -inf) per particle")
            if np.all(log_w == -np.inf):
                log_w = np.zeros_like(log_w)  # the measurement rules out every particle: keep the prediction
            w = np.exp(log_w - logsumexp(log_w))
            mean, spread = self._moments(self.particles_, w)
            keep = low_variance_resample(w, self.rng_)
        if config.max_measurement_lag > 0:
            self.history_ = np.concatenate([self.particles_[keep][None], self.history_[:, keep]])
            self.history_ = self.history_[: config.max_measurement_lag]
        corrected = self.particles_[keep]
        moved = self.proposal_.propagate(corrected, self.mode_columns_[keep], self.mode_belief_[keep], keep)
        self.particles_, self.mode_columns_, self.mode_belief_, probabilities = moved
        self.t_ += 1

        best = int(np.argmax(probabilities))
        agreement = float(probabilities[best])
        call_help = agreement < config.help_threshold
        decision = Decision(
            mode=HELP if call_help else int(self.modes_[best]),
            probabilities=probabilities,
            modes=self.modes_,
            agreement=agreement,
            help=call_help,
            mean=mean,
            spread=spread,
        )
        self.corrected_ = corrected
        if call_help:
            self.done_ = decision
        elif config.executed_mode != "ignored":
            self._take_command(best)
        return decision

    def execute(self, mode: int) -> None:
        """The robot executes ``mode`` instead of the decided command (a fail-safe above the filter chose another
        one the particles hold): unless ``executed_mode`` is "ignored" the particles take it as after a decision."""
        if getattr(self, "corrected_", None) is None or self.done_ is not None:
            raise ValueError("execute(mode) follows a step(z) that decided a mode")
        if int(mode) not in self._index:
            raise ValueError(f"mode {mode!r} is not one of the model's modes {self.modes_.tolist()}")
        if self.config.executed_mode != "ignored":
            self._take_command(self._index[int(mode)])

    def _take_command(self, column: int) -> None:
        """The robot executes the mode in ``column``: every particle takes it, and one that moved under another
        mode moves again under it ("redraw") or keeps its move ("relabel")."""
        moved_otherwise = np.flatnonzero(self.mode_columns_ != column)
        if moved_otherwise.size and self.config.executed_mode == "redraw":
            self.particles_ = self.particles_.copy()
            self.particles_[moved_otherwise] = self.proposal_.sample_states(
                self.corrected_[moved_otherwise], np.full(moved_otherwise.size, column))
        self.mode_columns_[:] = column
        self.mode_belief_ = np.zeros_like(self.mode_belief_)
        self.mode_belief_[:, column] = 1.0

    def _inject_around(self, z) -> None:
        """Redraw a share of the particles (chosen at random, keeping their modes) around the measurement z."""
        n = len(self.particles_)
        count = round(float(self.config.measurement_injection) * n)
        if count == 0:
            return
        z = np.asarray(z, dtype=float).reshape(-1)
        if z.shape != (self.n_dims_,) or not np.all(np.isfinite(z)):
            raise ValueError(f"measurement must be {self.n_dims_} finite numbers, got {z.tolist()}")
        std = np.broadcast_to(np.asarray(self.measurement_model.std, dtype=float), (self.n_dims_,))
        chosen = self.rng_.choice(n, count, replace=False)
        drawn = z + std * self.rng_.standard_normal((count, self.n_dims_))
        self.particles_ = self.particles_.copy()
        self.particles_[chosen] = wrap(drawn, self._periods, self._lows)

    def _moments(self, X: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        mean = w @ X
        spread = np.sqrt(np.maximum(w @ (X - mean) ** 2, 0.0))
        for dim in np.flatnonzero(self._periods > 0):
            mean[dim], spread[dim] = circular_moments(X[:, dim], self._lows[dim], self._periods[dim], w)
        return mean, spread

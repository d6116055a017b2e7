"""The particle filter with mode prediction (Algorithm 1) and what one of its steps decides.

    from shared.filter import ParticleFilter, GaussianMeasurement
    pf = ParticleFilter(model, GaussianMeasurement(std=0.05), n_particles=200, propagation="sample", rng=0)
    pf.reset(z0, m0)                 # particles around the first observation, all in the known mode m0
    decision = pf.step(z)            # Decision: decision.mode is the command for now (-1: call for help)
    decision = pf.step(None)         # a step without measurement: prediction only
    decision = pf.step(z, lag=2)     # a late measurement, of the pose two steps ago (max_measurement_lag >= 2)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import logsumexp

from shared.filter.kernels import BACKENDS, NUMBA_AVAILABLE
from shared.filter.proposals import PROPAGATIONS, PROPOSALS, ProposalSettings
from shared.filter.resampling import low_variance_resample
from shared.gait import HELP
from shared.models import _is_number
from shared.periodic import period_table, wrap


@dataclass(frozen=True)
class Decision:
    """What one filter step decided.

    mode          -- command to execute at the current pose (C[t]); -1 = call for help (terminal)
    probabilities -- (K,) predicted p(M = m | I_t) for the model's modes (Eq. 6), in ``modes`` order
    modes         -- (K,) mode labels of the columns of ``probabilities``
    majority      -- share of the particles (rao-blackwell: of the probability) held by the most likely mode
    help          -- True when the majority fell below the help threshold
    mean, spread  -- (d,) posterior mean and standard deviation of the current state x_t (after correction;
                     circular mean and circular std on periodic dims)
    """

    mode: int
    probabilities: np.ndarray
    modes: np.ndarray
    majority: float
    help: bool
    mean: np.ndarray
    spread: np.ndarray


class ParticleFilter:
    """Particle filter with mode prediction (Algorithm 1) over a fitted ``HybridModel``.

    Parameters
    ----------
    model : fitted HybridModel (or an object with the same ``state``/``mode``/``modes_``/``n_dims_``)
    measurement_model : object with ``logpdf(z, X) -> (Np,)``, e.g. ``GaussianMeasurement``
    n_particles : N_p
    n_candidates : N_q, candidates per particle for ``propagation="importance"``
    radius : η of the ball B_η(x) (scalar or per dimension); None = every move seen in the model's
        components plus 3 kernel widths, per dimension
    candidate_modes : how ``propagation="importance"`` draws its candidate modes: "uniform" over the modes
        (default; the authors' code) or "transition", from p(m_{t+1} | m_t) (the paper's text); see
        ``ImportanceProposal``
    propagation : "sample" (default), "importance" (Algorithm 3) or "rao-blackwell": one class each in
        ``shared.filter.proposals``
    help_threshold : call for help when the majority share is below this (paper: 0.25)
    init_spread : std (scalar or (d,)) of the prior around z0; None = the measurement model's ``std``
    backend : "numba" or "numpy" for the mode densities and the importance kernel (identical choices)
    truncation : the mode densities sum only the kernels within this many kernel widths of a particle
        (default ``TRUNCATION_WIDTHS``, shared/filter/kernels.py), so that a step's cost depends on the kernels
        near the particles rather than on all of them; None sums every kernel, exactly
    measurement_injection : fraction of the particles that each step, before the correction, are redrawn
        around the measurement (z + std·ε, the measurement model's ``std``): sensor resetting (Lenser &
        Veloso 2000; mixture MCL, Thrun et al. 2005 §8.3). A data-driven motion model predicts moves *seen
        in the demonstrations*; once the robot is off that tube no predicted particle lies near z and the
        cloud collapses on the least-bad one, far from the robot. The injected share keeps the filter on the
        robot. 0 (default) is Algorithm 1 as written.
    known_commands : when True, after each decision every particle takes the executed command as the mode it
        arrived under (the information vector I_t of §2.2 holds the executed modes), and a particle whose
        propagated mode was another one draws its move again from p(x'|x, executed mode): the predicted cloud is
        where the executed command takes the robot. Needed when modes differ in something the state does not
        show (the hexapod's gait height): sampled modes that disagree with the executed one would otherwise
        survive every correction; and without a measurement to weed them out (an occluded or dropped frame),
        moves the robot did not make would bias the prediction. "label": every particle takes the executed
        command as its mode but keeps its move, as the authors' 1-D code does (map_mode1.m); a redrawn move is
        worse where the state model knows no moves of the executed mode (past the end of the demonstrations the
        redraw falls back to the last move it knows and holds the cloud back). False (default) is Algorithm 1
        as written.
    max_measurement_lag : how many steps late a measurement may be (``step(z, lag=k)``). Each particle keeps
        the states its ancestors had over that many steps (resampling carries the history along), and a late
        measurement weights the particles by the state they had when it was taken: the correction is exact for
        the delay, with nothing re-run. 0 (default): measurements are of the current pose.
    rng : seed or numpy Generator; the same seed gives the same decisions

    State set by ``reset``: ``particles_`` (N_p, d); ``mode_columns_`` (N_p,), each particle's mode as a
    column of ``modes_``, and ``mode_belief_`` (N_p, K), its distribution over that mode; ``proposal_``, the
    propagation strategy; ``rng_``, the generator that every draw comes from.
    """

    def __init__(
        self,
        model,
        measurement_model,
        n_particles: int = 200,
        n_candidates: int = ProposalSettings.n_candidates,
        radius=ProposalSettings.radius,
        candidate_modes: str = ProposalSettings.candidate_modes,
        propagation: str = "sample",
        help_threshold: float = 0.25,
        init_spread=None,
        backend: str = ProposalSettings.backend,
        truncation: float | None = ProposalSettings.truncation,
        measurement_injection: float = 0.0,
        known_commands: bool | str = False,
        max_measurement_lag: int = 0,
        rng=None,
    ):
        self.model = model
        self.measurement_model = measurement_model
        self.n_particles = n_particles
        self.n_candidates = n_candidates
        self.radius = radius
        self.candidate_modes = candidate_modes
        self.propagation = propagation
        self.help_threshold = help_threshold
        self.init_spread = init_spread
        self.backend = backend
        self.truncation = truncation
        self.measurement_injection = measurement_injection
        self.known_commands = known_commands
        self.max_measurement_lag = max_measurement_lag
        self.rng = rng

    # ------------------------------------------------------------------ set-up
    def _validate(self) -> None:
        if self.propagation not in PROPAGATIONS:
            raise ValueError(f"propagation must be one of {PROPAGATIONS}, got {self.propagation!r}")
        if self.known_commands not in (False, True, "label"):
            raise ValueError(f"known_commands must be False, True or 'label', got {self.known_commands!r}")
        if self.backend not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}, got {self.backend!r}")
        if self.backend == "numba" and not NUMBA_AVAILABLE:
            raise ValueError("backend='numba' needs the numba package; install it or use backend='numpy'")
        for name in ("n_particles", "n_candidates"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        if self.truncation is not None and not (_is_number(self.truncation) and 0 < self.truncation < np.inf):
            raise ValueError(f"truncation must be None or a positive number of kernel widths, got {self.truncation!r}")
        lag = self.max_measurement_lag
        if isinstance(lag, bool) or not isinstance(lag, (int, np.integer)) or not 0 <= lag <= 100:
            raise ValueError(f"max_measurement_lag must be an integer in [0, 100], got {lag!r}")
        if not 0.0 <= float(self.help_threshold) <= 1.0:
            raise ValueError(f"help_threshold must lie in [0, 1], got {self.help_threshold}")
        if not 0.0 <= float(self.measurement_injection) < 1.0:
            raise ValueError(f"measurement_injection must lie in [0, 1), got {self.measurement_injection}")
        if self.measurement_injection > 0 and getattr(self.measurement_model, "std", None) is None:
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
        spread = self.init_spread if self.init_spread is not None else getattr(self.measurement_model, "std", None)
        if spread is None:
            raise ValueError("init_spread is None and the measurement model has no 'std' to spread the prior with")
        spread = np.broadcast_to(np.asarray(spread, dtype=float), (self.n_dims_,))
        if not np.all(np.isfinite(spread) & (spread >= 0)):
            raise ValueError(f"init_spread must be non-negative and finite, got {spread.tolist()}")

        self.rng_ = np.random.default_rng(self.rng)
        n = int(self.n_particles)
        self.particles_ = wrap(z0 + spread * self.rng_.standard_normal((n, self.n_dims_)), self._periods, self._lows)
        self.mode_columns_ = np.full(n, self._index[int(m0)], dtype=np.int64)
        self.mode_belief_ = np.zeros((n, len(self.modes_)))  # each particle's α over the mode it arrived under
        self.mode_belief_[:, self._index[int(m0)]] = 1.0
        #: history_[j]: each particle's ancestor's state j + 1 steps ago, for late measurements
        self.history_ = np.empty((0, n, self.n_dims_))
        self.t_ = 0
        self.done_: Decision | None = None
        self.corrected_: np.ndarray | None = None  # the last step's resampled states before they moved
        settings = ProposalSettings(n_candidates=int(self.n_candidates), radius=self.radius,
                                    candidate_modes=self.candidate_modes, backend=self.backend,
                                    truncation=self.truncation)
        self.proposal_ = PROPOSALS[self.propagation](self.model, self.rng_, self._periods, self._lows, settings)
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
        if isinstance(lag, bool) or not isinstance(lag, (int, np.integer)) or not 0 <= lag <= self.max_measurement_lag:
            raise ValueError(f"lag must be an integer in [0, max_measurement_lag={self.max_measurement_lag}], got {lag!r}")
        if z is None or lag > self.t_:  # no measurement, or one older than the episode
            w = np.full(len(self.particles_), 1.0 / len(self.particles_))
            mean, spread = self._moments(self.particles_, w)
            keep = np.arange(len(self.particles_))
        else:
            if self.measurement_injection > 0 and lag == 0:  # redraw around a measurement of where it is now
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
        if self.max_measurement_lag > 0:
            self.history_ = np.concatenate([self.particles_[keep][None], self.history_[:, keep]])
            self.history_ = self.history_[: self.max_measurement_lag]
        corrected = self.particles_[keep]
        moved = self.proposal_.propagate(corrected, self.mode_columns_[keep], self.mode_belief_[keep], keep)
        self.particles_, self.mode_columns_, self.mode_belief_, probabilities = moved
        self.t_ += 1

        best = int(np.argmax(probabilities))
        majority = float(probabilities[best])
        call_help = majority < float(self.help_threshold)
        decision = Decision(
            mode=HELP if call_help else int(self.modes_[best]),
            probabilities=probabilities,
            modes=self.modes_,
            majority=majority,
            help=call_help,
            mean=mean,
            spread=spread,
        )
        self.corrected_ = corrected
        if call_help:
            self.done_ = decision
        elif self.known_commands:
            self._take_command(best)
        return decision

    def execute(self, mode: int) -> None:
        """The robot executes ``mode`` instead of the decided command (a fail-safe above the filter chose another
        one the particles hold): with ``known_commands`` the particles take it as after a decision."""
        if getattr(self, "corrected_", None) is None or self.done_ is not None:
            raise ValueError("execute(mode) follows a step(z) that decided a mode")
        if int(mode) not in self._index:
            raise ValueError(f"mode {mode!r} is not one of the model's modes {self.modes_.tolist()}")
        if self.known_commands:
            self._take_command(self._index[int(mode)])

    def _take_command(self, column: int) -> None:
        """The robot executes the mode in ``column``: every particle takes it, and one that moved under another
        mode moves again under it (``known_commands`` True) or keeps its move ("label")."""
        moved_otherwise = np.flatnonzero(self.mode_columns_ != column)
        if moved_otherwise.size and self.known_commands != "label":
            self.particles_ = self.particles_.copy()
            self.particles_[moved_otherwise] = self.proposal_.sample_states(
                self.corrected_[moved_otherwise], np.full(moved_otherwise.size, column))
        self.mode_columns_[:] = column
        self.mode_belief_ = np.zeros_like(self.mode_belief_)
        self.mode_belief_[:, column] = 1.0

    def _inject_around(self, z) -> None:
        """Redraw a share of the particles (chosen at random, keeping their modes) around the measurement z."""
        n = len(self.particles_)
        count = round(float(self.measurement_injection) * n)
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
            period, low = self._periods[dim], self._lows[dim]
            angle = 2.0 * np.pi * (X[:, dim] - low) / period
            c, s = w @ np.cos(angle), w @ np.sin(angle)
            mean[dim] = low + np.mod(np.arctan2(s, c), 2.0 * np.pi) * period / (2.0 * np.pi)
            spread[dim] = np.sqrt(-2.0 * np.log(min(max(np.hypot(c, s), 1e-300), 1.0))) * period / (2.0 * np.pi)
        return mean, spread

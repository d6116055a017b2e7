"""The Bayesian policy: the particle filter with mode prediction over a fitted ``HybridModel`` (paper §3.3,
Algorithm 1), and its reasons to call for help.

    from shared.policy import BayesConfig, BayesPolicy
    policy = BayesPolicy(model, BayesConfig(), coverage)
    policy.reset(pose, initial_mode=gait.HS, seed=7, course=course)   # course: its map, for the step guard
    decision = policy.act(pose)                                        # PolicyDecision; mode -1: call for help

The reasons: too few particles agree (the paper's majority rule, ``FilterConfig.help_threshold``); the robot has
left what the demonstrations cover (``coverage``, shared/coverage.py; ``BayesConfig.coverage_help``); the
commanded step would come closer to an obstacle of the episode's course than ``GuardConfig.sigmas`` standard
deviations of the step error measured so far (``clearance``, shared/guard.py; only when ``reset`` is given the
course's map). On a robot without a map (``reset`` given no course), a fourth: the episode has run as many steps
as the longest demonstration without ending (``duration``, ``BayesConfig.duration_help``). Before the guard calls for help it tries the likeliest other mode that holds
``GuardConfig.fallback`` of the particles and whose step it passes, then (``GuardConfig.unheld``) the nearest mode
whose step it passes; with ``GuardConfig.lookahead`` it prefers, among those, a step that leaves a step open after
it. With the guard on, the coverage rule applies ``coverage_scale_guarded`` times beyond its threshold.

``act`` is called once per step, the first time with the pose given to ``reset``. A step may bring no measurement
(None) or a late one (``lag`` steps old). After a call for help every ``act`` answers the same help decision until
the next ``reset``: the task has ended (paper Eq. 2).
"""

from __future__ import annotations

from collections import deque

import numpy as np

from shared.course import Course
from shared.coverage import DemonstrationCoverage
from shared.filter import GaussianMeasurement, ParticleFilter
from shared.gait import HELP, check_code, height_of, nearest_modes, nominal_pose
from shared.guard import StepGuard
from shared.models import HybridModel
from shared.policy.config import BayesConfig
from shared.policy.decision import PolicyDecision, finite_tuple, state_vector


class BayesPolicy:
    """The particle filter, the coverage rule and the step guard, one episode at a time (module docstring)."""

    kind = "bayes"

    def __init__(self, model: HybridModel, config: BayesConfig = BayesConfig(),
                 coverage: DemonstrationCoverage | None = None):
        self.model = model
        self.config = config
        self.coverage = coverage

    def reset(self, pose, initial_mode: int, seed: int | None = None, course: Course | None = None) -> None:
        """New episode at ``pose``, the robot having arrived under ``initial_mode`` (C[-1]), on ``course`` (its
        map, for the step guard; None: no guard)."""
        config = self.config
        n_dims = int(self.model.n_dims_)
        if len(config.measurement_std) != n_dims:
            raise ValueError(f"measurement_std has {len(config.measurement_std)} values; the model's state has "
                             f"{n_dims} dimensions")
        periodic = dict(getattr(self.model, "periodic_", {}) or {})
        measurement = GaussianMeasurement(std=config.measurement_std, outlier_weight=config.outlier_weight,
                                          periodic=periodic or None)
        pose = state_vector(pose, n_dims)
        self.filter_ = ParticleFilter(self.model, measurement, config.filter,
                                      rng=config.seed if seed is None else seed).reset(pose, check_code(initial_mode))
        self.distance_: float | None = None  # to the nearest demonstrated pose at the last step, in kernel widths
        guard = config.guard
        self.guard_ = None if course is None or guard is None else StepGuard(
            course, guard.sigmas, directional=guard.directional, per_gait=guard.per_gait, noise=guard.noise)
        self.height_ = height_of(check_code(initial_mode))  # the gait height the robot stands at
        #: the guard's pose at the last decision (measured or dead-reckoned), the steps since a measurement, and
        #: the modes executed lately (a late measurement is dead-reckoned forward through them; the last one from a
        #: measured pose is the step error the guard learns from)
        self.reckoned_, self.unmeasured_ = pose, 0
        self.executed_: deque[int] = deque(maxlen=max(config.filter.max_measurement_lag, 1))
        self.helped_: PolicyDecision | None = None
        #: the commands given this episode, and the duration rule's limit (None: off)
        self.commands_ = 0
        longest = getattr(self.coverage, "longest_", None)
        self.duration_limit_ = longest if course is None and config.duration_help else None

    def act(self, pose, lag: int = 0) -> PolicyDecision:
        """The decision at this step: ``pose`` is its measurement, None when it has none, and ``lag`` says how
        many steps old the measurement is (one older than ``max_measurement_lag`` counts as none)."""
        if not hasattr(self, "filter_"):
            raise ValueError("call reset(pose, initial_mode) before act(pose)")
        if self.helped_ is not None:
            return self.helped_
        n_dims = int(self.model.n_dims_)
        measured = pose is not None and lag <= self.config.filter.max_measurement_lag
        z = state_vector(pose, n_dims) if measured else None
        decision = self.filter_.step(z, lag=lag) if measured else self.filter_.step(None)
        probabilities = {int(m): float(p) for m, p in zip(decision.modes, decision.probabilities)}
        mode, reason = int(decision.mode), "majority" if decision.help else ""
        now = z if measured and lag == 0 else None
        where = np.asarray(decision.mean) if now is None else now  # the measurement of now, else the estimate
        if mode != HELP and self.config.coverage_help and self.coverage is not None:
            distance = float(self.coverage.distance(where)[0])
            scale = 1.0 if self.guard_ is None else self.config.coverage_scale_guarded
            if self.coverage.uncovered(distance, self.distance_, scale):
                mode, reason = HELP, "coverage"
            self.distance_ = distance
        if mode != HELP and self.duration_limit_ is not None and self.commands_ >= self.duration_limit_:
            mode, reason = HELP, "duration"
        self.commands_ += 1
        if mode != HELP and self.guard_ is not None:
            if now is not None and self.unmeasured_ == 0 and self.executed_:  # a measured step, start to end
                self.guard_.observe(self.reckoned_, self.executed_[-1], now)
                if self.config.guard.noise:
                    self._widen_measurement_model()
            here, unmeasured = self._reckon(z, lag)
            safe = self._safe_mode(here, mode, probabilities, unmeasured)
            if safe == HELP:
                mode, reason = HELP, "clearance"
            else:
                if safe != mode:
                    self.filter_.execute(safe)  # the particles move under the mode the robot will execute
                mode, self.height_ = safe, height_of(safe)
                self.reckoned_, self.unmeasured_ = here, unmeasured
                self.executed_.append(safe)
        result = PolicyDecision(mode, probabilities, float(decision.agreement), finite_tuple(decision.mean),
                                finite_tuple(decision.spread), reason)
        if result.help:
            self.helped_ = result
        return result

    def _widen_measurement_model(self) -> None:
        """The filter's measurement std widened to the reading noise the guard has learned (x and y from the
        forward and lateral noise, θ from the heading's), never below ``BayesConfig.measurement_std``: noisier
        readings spread the belief rather than pull it about."""
        configured = np.asarray(self.config.measurement_std, dtype=float)
        if configured.size != 3:
            return
        forward, lateral, heading = self.guard_.noise_variance_
        learned = np.sqrt([0.5 * (forward + lateral)] * 2 + [heading])
        self.filter_.measurement_model.std = np.maximum(configured, learned)

    def _reckon(self, measured: np.ndarray | None, lag: int) -> tuple[np.ndarray, int]:
        """Where the guard checks this step from, and over how many steps that pose was dead-reckoned: the
        measurement, moved on by the slip-free steps of the ``lag`` modes executed since it was taken; without
        one, the last such pose moved on by the step executed from it."""
        params = self.guard_.course.gait
        if measured is not None:
            here, since = measured, list(self.executed_)[len(self.executed_) - min(lag, len(self.executed_)):]
        else:
            here, since, lag = self.reckoned_, list(self.executed_)[-1:], self.unmeasured_ + 1
        for executed in since:
            here = nominal_pose(here, executed, params)
        return here, lag

    def _safe_mode(self, where: np.ndarray, mode: int, probabilities: dict[int, float], unmeasured: int = 0) -> int:
        """The first candidate whose step the guard passes from ``where``: ``mode``, then the other modes that hold
        at least ``GuardConfig.fallback`` of the particles, likeliest first, then (``unheld``) the rest in
        ``gait.nearest_modes(mode)`` order; with ``lookahead``, first the first that leaves a step open after it;
        HELP when none passes."""
        guard = self.config.guard
        candidates = [mode]
        if guard.fallback is not None:
            held = sorted(((p, m) for m, p in probabilities.items()
                           if m not in (mode, HELP) and p > 0 and p >= guard.fallback), reverse=True)
            candidates += [other for _, other in held]
            if guard.unheld:
                known = set(self.filter_.modes_.tolist())  # the particles cannot move under any other mode
                candidates += [other for other in nearest_modes(mode) if other not in candidates and other in known]
        tiers = (True, False) if guard.lookahead else (False,)
        return next((other for lookahead in tiers for other in candidates
                     if self.guard_.is_safe(where, other, self.height_, lookahead=lookahead, unmeasured=unmeasured)),
                    HELP)

    @property
    def particles(self) -> np.ndarray:
        """(N_p, d) particle states after the last ``act`` (the predicted next states)."""
        return self.filter_.particles_.copy()

"""One interface for the four imitation policies, so the policy service and the experiment drive them alike.

    from services.policy.policies import BayesConfig, BayesPolicy, TrainedPolicies
    policy = BayesPolicy(model, BayesConfig())          # particle filter (paper §3.3) over a HybridModel
    policy.reset(pose, initial_mode=gait.HS, course=c)  # start of an episode: first pose, mode before it, map
    decision = policy.act(pose)                         # PolicyDecision; decision.mode == -1: call for help

    policies = TrainedPolicies(ModelBundle.from_bytes(blob))  # a model bundle (shared/bundle.py)
    policies.make("knn")                                # a fresh policy of one kind: "bayes", "knn", "gmm" or "bc"

``act`` is called once per step, the first time with the pose given to ``reset`` (the filter's convention,
shared/filter/). A step may bring no measurement (markers occluded, a frame dropped): the baselines' ``act(None)``
then decides on the last measurement they had. After a call for help (mode -1) every policy keeps answering -1
until its next ``reset``: the task has ended (paper Eq. 2). The baselines (shared/baselines.py) travel in the
bundle with the Bayesian model, fitted on the same demonstrations; KNN and GMM look at the pose only, behaviour
cloning (bc) also at the mode it commanded last, its one memory, and never calls for help.

``BayesConfig`` holds the filter's settings; its defaults are the only place they are written down.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import asdict, dataclass, field, fields

import numpy as np

from shared.baselines import BCPolicy, GMMPolicy, KNNPolicy
from shared.bundle import ModelBundle
from shared.course import Course
from shared.coverage import DemonstrationCoverage
from shared.filter import CANDIDATE_MODES, PROPAGATIONS, GaussianMeasurement, ParticleFilter
from shared.gait import HELP, STATE_DIMS, check_code, height_of, nearest_modes, nominal_pose
from shared.guard import StepGuard
from shared.models import HybridModel

#: the policy kinds, in the order of the paper's Table 1
POLICY_KINDS = ("bayes", "knn", "gmm", "bc")


@dataclass(frozen=True)
class PolicyDecision:
    """What a policy decided at one pose.

    mode          -- command to execute now; -1 calls for help (and ends the policy's episode)
    probabilities -- {mode: p} the policy's belief about the next mode (sums to 1)
    majority      -- probability of the most likely mode (the filter: share of particles agreeing)
    mean, spread  -- (x, y, θ) the pose estimate and its spread (baselines: the last measured pose, zero spread)
    help_reason   -- why it calls for help: "majority" (too few particles agree), "coverage" (out of the
                     demonstrations, shared/coverage.py), "clearance" (the step would come too close to an
                     obstacle, shared/guard.py), the baselines' own rule ("classifier"); "" otherwise
    """

    mode: int
    probabilities: dict[int, float]
    majority: float
    mean: tuple[float, float, float]
    spread: tuple[float, float, float]
    help_reason: str = ""

    @property
    def help(self) -> bool:
        return self.mode == HELP

    @property
    def likeliest(self) -> int:
        """The mode with the largest probability (a walking mode even when ``mode`` is -1)."""
        return max(self.probabilities, key=self.probabilities.__getitem__)


@dataclass(frozen=True)
class BayesConfig:
    """Particle-filter settings of the Bayesian policy (see shared/filter/ for what each one does).

    measurement_std is the per-axis (x m, y m, θ rad) std of the Gaussian measurement model; ``seed`` seeds
    the filter's random stream (``reset(..., seed=)`` overrides it per episode).
    """

    n_particles: int = 300
    propagation: str = "sample"
    #: how "importance" draws its candidate modes (shared/filter ParticleFilter)
    candidate_modes: str = "uniform"
    measurement_std: tuple[float, float, float] = (0.01, 0.01, 0.02)
    outlier_weight: float = 0.0
    help_threshold: float = 0.25
    measurement_injection: float = 0.1
    known_commands: bool = True
    max_measurement_lag: int = 5
    coverage_help: bool = True
    #: with the step guard on, the coverage rule calls for help only this many times beyond its threshold
    coverage_scale_guarded: float = 1.5
    #: standard deviations of the measured step error a commanded step keeps from obstacles (shared/guard.py);
    #: None: no step guard
    guard_sigmas: float | None = 1.75
    #: when the guard refuses the likeliest mode, it takes the likeliest other mode whose step it passes and that
    #: some particles hold, at least this share of them, before it calls for help; None: it calls for help
    guard_fallback: float | None = 0.0
    #: when no mode the particles hold passes (and guard_fallback is not None), the guard takes the walking mode
    #: nearest the likeliest one whose step it passes (gait.nearest_modes), before it calls for help
    guard_unheld: bool = True
    #: a step passes the guard only if some step from where it ends passes too (shared/guard.py); the guard then
    #: tries every candidate so, and only when none leaves a step open, the first that passes alone
    guard_lookahead: bool = True
    seed: int | None = 0

    def __post_init__(self) -> None:
        if isinstance(self.n_particles, bool) or not isinstance(self.n_particles, int) or self.n_particles < 1:
            raise ValueError(f"n_particles must be a positive int, got {self.n_particles!r}")
        if self.propagation not in PROPAGATIONS:
            raise ValueError(f"propagation must be one of {PROPAGATIONS}, got {self.propagation!r}")
        if self.candidate_modes not in CANDIDATE_MODES:
            raise ValueError(f"candidate_modes must be one of {CANDIDATE_MODES}, got {self.candidate_modes!r}")
        std = tuple(float(s) for s in self.measurement_std)
        if len(std) != STATE_DIMS or not all(math.isfinite(s) and s > 0 for s in std):
            raise ValueError(f"measurement_std must be 3 positive numbers (x m, y m, θ rad), got {self.measurement_std!r}")
        object.__setattr__(self, "measurement_std", std)
        if not 0.0 <= self.outlier_weight < 1.0:
            raise ValueError(f"outlier_weight must lie in [0, 1), got {self.outlier_weight!r}")
        if not 0.0 <= self.help_threshold <= 1.0:
            raise ValueError(f"help_threshold must lie in [0, 1], got {self.help_threshold!r}")
        if not 0.0 <= self.measurement_injection < 1.0:
            raise ValueError(f"measurement_injection must lie in [0, 1), got {self.measurement_injection!r}")
        _check_in("coverage_scale_guarded", self.coverage_scale_guarded, 1.0, 10.0)
        _check_in("guard_sigmas", self.guard_sigmas, 0.0, 10.0, optional=True)
        _check_in("guard_fallback", self.guard_fallback, 0.0, 1.0, optional=True)
        for name in ("guard_unheld", "guard_lookahead"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} must be a bool, got {getattr(self, name)!r}")
        lag = self.max_measurement_lag
        if isinstance(lag, bool) or not isinstance(lag, int) or not 0 <= lag <= 100:
            raise ValueError(f"max_measurement_lag must be an int in [0, 100], got {lag!r}")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, values: dict) -> BayesConfig:
        """A config from a (partial) dict such as ``{"n_particles": 400}``; unknown keys are a ValueError."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"unknown BayesConfig field(s) {unknown}; expected some of {sorted(known)}")
        return cls(**values)


def _check_in(name: str, value, low: float, high: float, optional: bool = False) -> None:
    """A number (not a bool) in [low, high], or None when ``optional``; else a ValueError naming the setting."""
    if optional and value is None:
        return
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not low <= value <= high:
        either = "None or " if optional else ""
        raise ValueError(f"{name} must be {either}a number in [{low:g}, {high:g}], got {value!r}")


def _pose(pose) -> np.ndarray:
    pose = np.asarray(pose, dtype=float).reshape(-1)
    if pose.shape != (STATE_DIMS,) or not np.all(np.isfinite(pose)):
        raise ValueError(f"pose must be a finite (x, y, θ) triple, got {pose.tolist()}")
    return pose


def _triple(values) -> tuple[float, float, float]:
    """Finite floats for the wire (a degenerate circular spread can come out NaN: report it as 0)."""
    return tuple(float(v) for v in np.nan_to_num(np.asarray(values, dtype=float), nan=0.0))  # type: ignore[return-value]


class BayesPolicy:
    """The particle filter with mode prediction over a fitted ``HybridModel`` (Algorithm 1), and its three reasons to
    call for help: too few particles agree (the paper's majority rule), the robot has left what the demonstrations
    cover (``coverage``, shared/coverage.py; ``BayesConfig.coverage_help`` switches it off), or the commanded step
    would come closer to an obstacle of the episode's course than ``BayesConfig.guard_sigmas`` standard deviations
    of the step error measured so far (``clearance``, shared/guard.py; only when ``reset`` is given the course's
    map; first it tries the likeliest other mode that holds ``BayesConfig.guard_fallback`` of the particles and
    whose step it passes, then, with ``BayesConfig.guard_unheld``, the nearest mode whose step it passes; with
    ``BayesConfig.guard_lookahead`` it prefers, among those, a step that leaves a step open after it). With the
    guard on, the coverage rule, there for the collisions it cannot see, is left for what only it sees, a robot far
    out of the demonstrations: it applies ``coverage_scale_guarded`` times beyond its threshold."""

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
        periodic = dict(getattr(self.model, "periodic_", {}) or {})
        measurement = GaussianMeasurement(std=config.measurement_std, outlier_weight=config.outlier_weight,
                                          periodic=periodic or None)
        self.filter_ = ParticleFilter(
            self.model, measurement, n_particles=config.n_particles, propagation=config.propagation,
            candidate_modes=config.candidate_modes,
            help_threshold=config.help_threshold, measurement_injection=config.measurement_injection,
            known_commands=config.known_commands, max_measurement_lag=config.max_measurement_lag,
            rng=config.seed if seed is None else seed,
        ).reset(_pose(pose), check_code(initial_mode))
        self.distance_: float | None = None  # to the nearest demonstrated pose at the last step, in kernel widths
        self.guard_ = None if course is None or config.guard_sigmas is None else StepGuard(course, config.guard_sigmas)
        self.height_ = height_of(check_code(initial_mode))  # the gait height the robot stands at
        #: the guard's pose at the last decision (measured or dead-reckoned), the steps since a measurement, and
        #: the modes executed lately (a late measurement is dead-reckoned forward through them; the last one from a
        #: measured pose is the step error the guard learns from)
        self.reckoned_, self.unmeasured_ = _pose(pose), 0
        self.executed_: deque[int] = deque(maxlen=max(config.max_measurement_lag, 1))
        self.helped_: PolicyDecision | None = None

    def act(self, pose, lag: int = 0) -> PolicyDecision:
        """The decision at this step: ``pose`` is its measurement, None when it has none, and ``lag`` says how
        many steps old the measurement is (one older than ``max_measurement_lag`` counts as none)."""
        if not hasattr(self, "filter_"):
            raise ValueError("call reset(pose, initial_mode) before act(pose)")
        if self.helped_ is not None:
            return self.helped_
        measured = pose is not None and lag <= self.config.max_measurement_lag
        decision = self.filter_.step(_pose(pose), lag=lag) if measured else self.filter_.step(None)
        probabilities = {int(m): float(p) for m, p in zip(decision.modes, decision.probabilities)}
        mode, reason = int(decision.mode), "majority" if decision.help else ""
        now = _pose(pose) if measured and lag == 0 else None
        where = np.asarray(decision.mean) if now is None else now  # the measurement of now, else the estimate
        if mode != HELP and self.config.coverage_help and self.coverage is not None:
            distance = float(self.coverage.distance(where)[0])
            scale = 1.0 if self.guard_ is None else self.config.coverage_scale_guarded
            if self.coverage.uncovered(distance, self.distance_, scale):
                mode, reason = HELP, "coverage"
            self.distance_ = distance
        if mode != HELP and self.guard_ is not None:
            if now is not None and self.unmeasured_ == 0 and self.executed_:  # a measured step, start to end
                self.guard_.observe(self.reckoned_, self.executed_[-1], now)
            here, unmeasured = self._reckon(_pose(pose) if measured else None, lag)
            safe = self._safe_mode(here, mode, probabilities, unmeasured)
            if safe == HELP:
                mode, reason = HELP, "clearance"
            else:
                if safe != mode:
                    self.filter_.execute(safe)  # the particles move under the mode the robot will execute
                mode, self.height_ = safe, height_of(safe)
                self.reckoned_, self.unmeasured_ = here, unmeasured
                self.executed_.append(safe)
        result = PolicyDecision(mode, probabilities, float(decision.majority), _triple(decision.mean),
                                _triple(decision.spread), reason)
        if result.help:
            self.helped_ = result
        return result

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
        at least ``guard_fallback`` of the particles, likeliest first, then (``guard_unheld``) the rest in
        ``gait.nearest_modes(mode)`` order; with ``guard_lookahead``, first the first that leaves a step open
        after it; HELP when none passes."""
        share = self.config.guard_fallback
        candidates = [mode]
        if share is not None:
            held = sorted(((p, m) for m, p in probabilities.items() if m not in (mode, HELP) and p > 0 and p >= share),
                          reverse=True)
            candidates += [other for _, other in held]
            if self.config.guard_unheld:
                known = set(self.filter_.modes_.tolist())  # the particles cannot move under any other mode
                candidates += [other for other in nearest_modes(mode) if other not in candidates and other in known]
        tiers = (True, False) if self.config.guard_lookahead else (False,)
        return next((other for lookahead in tiers for other in candidates
                     if self.guard_.is_safe(where, other, self.height_, lookahead=lookahead, unmeasured=unmeasured)),
                    HELP)

    @property
    def particles(self) -> np.ndarray:
        """(N_p, 3) particle states after the last ``act`` (the predicted next poses)."""
        return self.filter_.particles_.copy()


class ClassifierPolicy:
    """A pose -> mode classifier (``KNNPolicy`` or ``GMMPolicy``) behind the policy interface."""

    def __init__(self, classifier: KNNPolicy | GMMPolicy | BCPolicy, kind: str):
        self.classifier = classifier
        self.kind = kind

    def reset(self, pose, initial_mode: int, seed: int | None = None, course: Course | None = None) -> None:
        """New episode at ``pose``, its last measurement so far. KNN and GMM have no memory: the help latch is
        cleared, ``initial_mode`` and ``seed`` are unused. ``course`` is unused too: the baselines are the
        paper's, with no step guard."""
        self.pose_ = _pose(pose)
        check_code(initial_mode)
        self.helped_: PolicyDecision | None = None

    def act(self, pose=None, lag: int = 0) -> PolicyDecision:
        """The decision at ``pose``; at the last measured pose when None (this step brought no measurement). A
        measurement ``lag`` steps late is taken as it is: a classifier has no model of the moves made since."""
        if not hasattr(self, "helped_"):
            raise ValueError("call reset(pose, initial_mode) before act(pose)")
        if isinstance(lag, bool) or not isinstance(lag, (int, np.integer)) or lag < 0:
            raise ValueError(f"lag must be a non-negative number of steps, got {lag!r}")
        if self.helped_ is not None:
            return self.helped_
        if pose is not None:
            self.pose_ = _pose(pose)
        shares, mode = self._classify(self.pose_[None, :])
        probabilities = {int(m): float(p) for m, p in zip(self.classifier.classes_, shares)}
        decision = PolicyDecision(mode, probabilities, float(shares.max()), _triple(self.pose_), (0.0, 0.0, 0.0),
                                  "classifier" if mode == HELP else "")
        if decision.help:
            self.helped_ = decision
        return decision

    def _classify(self, X: np.ndarray) -> tuple[np.ndarray, int]:
        """The classifier's mode probabilities at the one pose in ``X`` (1, 3) and the mode it commands there."""
        return self.classifier.predict_proba(X)[0], int(self.classifier.predict(X)[0])


class MemoryClassifierPolicy(ClassifierPolicy):
    """A (pose, previous mode) -> mode classifier (``BCPolicy``) behind the policy interface. Its memory is the
    mode it commanded last, the initial mode after ``reset``; it never calls for help (shared/baselines.py)."""

    def reset(self, pose, initial_mode: int, seed: int | None = None, course: Course | None = None) -> None:
        """New episode at ``pose``, the robot standing in ``initial_mode`` (``seed`` unused: BC draws nothing;
        ``course`` unused: no step guard)."""
        if initial_mode not in self.classifier.previous_modes_:
            raise ValueError(f"initial mode {initial_mode} is none the {self.kind} policy was fitted to follow "
                             f"({self.classifier.previous_modes_.tolist()})")
        super().reset(pose, initial_mode, seed, course)
        self.previous_mode_ = int(initial_mode)

    def _classify(self, X: np.ndarray) -> tuple[np.ndarray, int]:
        shares = self.classifier.predict_proba(X, self.previous_mode_)[0]
        self.previous_mode_ = int(self.classifier.classes_[shares.argmax()])
        return shares, self.previous_mode_


@dataclass(frozen=True)
class TrainedPolicies:
    """Fresh policies of every kind from one model bundle (the Bayesian model and its fitted baselines)."""

    bundle: ModelBundle
    config: BayesConfig = field(default_factory=BayesConfig)

    def make(self, kind: str) -> BayesPolicy | ClassifierPolicy:
        """A fresh policy of ``kind`` (one of ``POLICY_KINDS``)."""
        if kind == "bayes":
            return BayesPolicy(self.bundle.model, self.config, self.bundle.coverage)
        if kind == "knn":
            return ClassifierPolicy(self.bundle.knn, kind)
        if kind == "gmm":
            return ClassifierPolicy(self.bundle.gmm, kind)
        if kind == "bc":
            return MemoryClassifierPolicy(self.bundle.bc, kind)
        raise ValueError(f"unknown policy {kind!r}; expected one of {POLICY_KINDS}")

    @property
    def initial_mode(self) -> int:
        """The mode the robot is in before its first command: the model's, else HS (standing high)."""
        return self.bundle.initial_mode

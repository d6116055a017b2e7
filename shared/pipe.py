"""The 1-D pipe-inspection robot of paper §4: plant, demonstrator, demonstrations and the imitation experiment.

    from shared.pipe import PipeRobot, DemonstratorRule, generate_demonstrations
    demos = generate_demonstrations(n_demos=10, n_steps=100, rng=np.random.default_rng(0))  # [(Z, C), ...]
    robot = PipeRobot(seed=0); x, info = robot.reset(); x, reward, terminated, truncated, info = robot.step(FAST)

    from shared import pipe
    setup = pipe.preset_setup("authors").override(filter={"propagation": "sample"})
    experiment = pipe.run_experiment(setup, points=(2.0, 6.0), seed=0)   # demonstrations, fit, imitation
    experiment.run.mode_agreement, experiment.run.slowed_at((2.0, 6.0))

The plant is ``X[t+1] = X[t] + v(M[t])·ΔT + ε`` with mode 1 = fast and mode 2 = slow. The demonstrator slows
down near the points of interest: it commands the slow mode at x when ``Σ_p N(x; p, scale²) > threshold``
(N the normal pdf). Defaults follow the authors' 1-D code: ΔT = 0.05, v = (5, 1), noise std 0.001, points of
interest (2, 6), threshold 0.3, unit scale; demonstrations start at x = 0 in the fast mode.

The demonstrations follow the indexing convention of ``shared.models``: ``C[t]`` is the mode the demonstrator
commands at pose ``Z[t]`` and it drives the move ``Z[t] -> Z[t+1]``.
"""

from __future__ import annotations

import copy
import dataclasses
import numbers
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from shared import training
from shared.filter import ALGORITHM_1, GaussianMeasurement, ParticleFilter
from shared.models import HybridModel

FAST = 1
SLOW = 2
DEFAULT_POINTS = (2.0, 6.0)
DEFAULT_SPEEDS = (5.0, 1.0)
DEFAULT_DT = 0.05
DEFAULT_NOISE_STD = 0.001


def _as_points(points: Sequence[float]) -> np.ndarray:
    values = np.asarray(points, dtype=float).ravel()
    if values.size == 0 or not np.all(np.isfinite(values)):
        raise ValueError(f"points of interest must be a non-empty list of finite numbers, got {points!r}")
    return values


@dataclass(frozen=True)
class DemonstratorRule:
    """The demonstrator's statistical rule: slow (mode 2) where the bumps around the points of interest are high."""

    points: tuple[float, ...] = DEFAULT_POINTS
    threshold: float = 0.3
    scale: float = 1.0

    def __post_init__(self):
        object.__setattr__(self, "points", tuple(float(p) for p in _as_points(self.points)))
        if not (np.isfinite(self.scale) and self.scale > 0):
            raise ValueError(f"scale must be a positive number, got {self.scale}")
        if not np.isfinite(self.threshold):
            raise ValueError(f"threshold must be a finite number, got {self.threshold}")

    def score(self, x) -> np.ndarray:
        """``Σ_p N(x; p, scale²)`` for each x (any shape)."""
        x = np.asarray(x, dtype=float)
        z = (x[..., None] - np.asarray(self.points)) / self.scale
        return np.exp(-0.5 * z**2).sum(axis=-1) / (self.scale * np.sqrt(2.0 * np.pi))

    def __call__(self, x) -> np.ndarray:
        """Mode commanded at each position x: SLOW where the score exceeds the threshold, else FAST."""
        return np.where(self.score(x) > self.threshold, SLOW, FAST)


class PipeOperator:
    """The demonstrator as the operator of a pipe robot on the bus (services/teleop): the rule's mode at the measured
    position, the first entry of the pose; it has no memory, so taking over is nothing to prepare."""

    def __init__(self, rule: DemonstratorRule | None = None):
        self.rule = rule or DemonstratorRule()

    def act(self, measurement, height: str | None = None) -> int:
        """The mode commanded at ``measurement`` (its first entry is the position); ``height`` is unused."""
        return int(self.rule(float(measurement[0])))

    def take_over(self, measurement) -> None:
        """Nothing to do: the rule depends on the position only."""


class PipeRobot:
    """Gymnasium-style simulation of the pipe robot; the observation is the true position, shape (1,).

    ``seed`` (an int, or a Generator used as is) starts the stream of the process noise. ``step`` returns
    ``(obs, reward, terminated, truncated, info)``: the reward is always 0.0 (imitation has no reward), the
    episode never terminates and is truncated after ``max_steps`` steps (None: never).
    """

    def __init__(
        self,
        dt: float = DEFAULT_DT,
        speeds: Sequence[float] = DEFAULT_SPEEDS,
        noise_std: float = DEFAULT_NOISE_STD,
        start: float = 0.0,
        max_steps: int | None = None,
        seed: int | np.random.Generator | None = None,
    ):
        self.dt = float(dt)
        self.speeds = tuple(float(v) for v in speeds)
        self.noise_std = float(noise_std)
        self.start = float(start)
        self.max_steps = max_steps
        if not (self.dt > 0 and np.isfinite(self.dt)):
            raise ValueError(f"dt must be a positive number, got {dt}")
        if len(self.speeds) != 2 or not np.all(np.isfinite(self.speeds)):
            raise ValueError(f"speeds must be two finite numbers (fast, slow), got {speeds!r}")
        if not (self.noise_std >= 0 and np.isfinite(self.noise_std)):
            raise ValueError(f"noise_std must be a non-negative number, got {noise_std}")
        self._rng = np.random.default_rng(seed)
        self._x: float | None = None

    def reset(
        self, *, seed: int | np.random.Generator | None = None, options: dict | None = None
    ) -> tuple[np.ndarray, dict]:
        """Put the robot at ``options["start"]`` (``start`` when that is absent or None). ``seed`` restarts
        the process noise's stream; None keeps the current one."""
        options = dict(options or {})
        unknown = sorted(set(options) - {"start"})
        if unknown:
            raise ValueError(f"unknown reset option(s) {unknown}; the only option is 'start' (a position)")
        start = self.start if options.get("start") is None else options["start"]
        if not isinstance(start, numbers.Real) or not np.isfinite(start):
            raise ValueError(f"start must be a finite number (a position), got {start!r}")
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        self._x = float(start)
        self._t = 0
        return np.array([self._x]), {"t": 0}

    def step(self, mode: int) -> tuple[np.ndarray, float, bool, bool, dict]:
        """Move one ΔT under ``mode`` (1 = fast, 2 = slow)."""
        if self._x is None:
            raise ValueError("call reset() before step()")
        if int(mode) not in (FAST, SLOW):
            raise ValueError(f"mode must be {FAST} (fast) or {SLOW} (slow), got {mode!r}")
        self._x += self.speeds[int(mode) - 1] * self.dt + self.noise_std * self._rng.standard_normal()
        self._t += 1
        truncated = self.max_steps is not None and self._t >= self.max_steps
        return np.array([self._x]), 0.0, False, truncated, {"t": self._t}


def generate_demonstrations(
    n_demos: int = 10,
    n_steps: int = 100,
    rule: DemonstratorRule | None = None,
    robot: PipeRobot | None = None,
    rng: np.random.Generator | None = None,
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Run the demonstrator ``n_demos`` times for ``n_steps`` poses each; returns ``[(Z (n, 1), C (n,)), ...]``.

    Each run starts at the robot's start position; ``C[t] = rule(Z[t])`` drives ``Z[t] -> Z[t+1]``.
    """
    if int(n_demos) < 1 or int(n_steps) < 2:
        raise ValueError(f"need n_demos >= 1 and n_steps >= 2, got {n_demos} and {n_steps}")
    rule = rule or DemonstratorRule()
    robot = robot or PipeRobot()
    rng = rng if rng is not None else np.random.default_rng()
    demos = []
    for _ in range(int(n_demos)):
        x, _ = robot.reset(seed=rng)
        Z, C = np.empty((int(n_steps), 1)), np.empty(int(n_steps), dtype=int)
        for t in range(int(n_steps)):
            Z[t], C[t] = x, int(rule(x[0]))
            x = robot.step(C[t])[0]
        demos.append((Z, C))
    return demos


@dataclass(frozen=True)
class ImitationRun:
    """A closed-loop imitation: per step t the true pose, the measurement and what the filter decided."""

    positions: np.ndarray  # (n,) true x_t
    measurements: np.ndarray  # (n,) z_t
    modes: np.ndarray  # (n,) chosen command at x_t (-1: call for help)
    demonstrator_modes: np.ndarray  # (n,) the rule's command at x_t
    probabilities: np.ndarray  # (n, K) predicted mode probabilities
    step_seconds: np.ndarray  # (n,) wall time of each filter step

    @property
    def mode_agreement(self) -> float:
        """Fraction of steps whose chosen mode equals the demonstrator's at the robot's true position."""
        return float(np.mean(self.modes == self.demonstrator_modes))

    def slowed_at(self, points: Sequence[float], reach: float = 1.0) -> list[float]:
        """Points of interest within ``reach`` of which the robot ran at least one step in the slow mode."""
        slow = self.positions[self.modes == SLOW]
        return [float(p) for p in points if np.any(np.abs(slow - p) <= reach)]


def imitate(particle_filter, rule: DemonstratorRule, robot: PipeRobot, sensor, n_steps: int,
            rng: np.random.Generator) -> ImitationRun:
    """Drive ``robot`` from its start for ``n_steps`` with the filter's chosen modes (paper §4).

    Measurements come from ``sensor.sample`` of the true state (e.g. a ``GaussianMeasurement``); with
    ``sensor=None`` they are the true state itself, as the authors' code feeds them. The filter starts in the
    fast mode. The run stops early when the filter calls for help (that step is recorded with mode -1).
    """

    def measure(x: np.ndarray) -> np.ndarray:
        return x.copy() if sensor is None else sensor.sample(x, rng)

    x, _ = robot.reset(seed=rng)
    z = measure(x)
    particle_filter.reset(z, FAST)
    rows = []
    for _ in range(int(n_steps)):
        start = time.perf_counter()
        decision = particle_filter.step(z)
        elapsed = time.perf_counter() - start
        rows.append((x[0], z[0], decision.mode, int(rule(x[0])), decision.probabilities, elapsed))
        if decision.help:
            break
        x = robot.step(decision.mode)[0]
        z = measure(x)
    positions, measurements, modes, demo_modes, probabilities, seconds = zip(*rows)
    return ImitationRun(np.array(positions), np.array(measurements), np.array(modes, dtype=int),
                        np.array(demo_modes, dtype=int), np.array(probabilities), np.array(seconds))


@dataclass(frozen=True)
class PipeSetup:
    """Everything a pipe experiment is set up with but its seed and points of interest; a preset is one.

    n_demos, n_steps -- demonstrations, and poses in each (and steps of the imitation run)
    training         -- overrides of the "paper" training preset (``shared.training``): HybridModel parameters
    filter           -- ``FilterConfig`` settings on top of ``ALGORITHM_1`` (the filter as the paper writes it)
    sensor           -- ``GaussianMeasurement`` keyword arguments the readings are drawn with; None: the true
                        position. The filter's measurement model is always ``GaussianMeasurement()``, the
                        authors' model.
    """

    n_demos: int = 10
    n_steps: int = 100
    training: Mapping = field(default_factory=dict)
    filter: Mapping = field(default_factory=dict)
    sensor: Mapping | None = field(default_factory=dict)

    def override(self, training: Mapping | None = None, filter: Mapping | None = None, **fields) -> PipeSetup:
        """This set-up with ``training`` and ``filter`` merged into its own and the other ``fields`` replaced."""
        return dataclasses.replace(self, training={**self.training, **(training or {})},
                                   filter={**self.filter, **(filter or {})}, **fields)


DEFAULT = "default"
AUTHORS = "authors"
#: Algorithm 3's candidate states in the authors' code: 50 uniform in x ± 0.5. Both presets take them: the
#: filter's default reach (every move of the model + 3 widths) is too short on the pipe, where between the
#: sparse components of p(x'|x, m) the mass sits at the nearest component's x', further away than its move.
_AUTHORS_CANDIDATES = {"n_candidates": 50, "radius": 0.5}
#: the pipe experiment's presets. "default": h = 0.01, 200 particles, readings with noise std 0.05 and 5 % outliers
#: at 0 (narrower than the filter's model, the authors'). "authors": the set-up of the authors' MATLAB code
#: (one_dim_particle_filter.m, map_mode1.m): kernel covariance 0.0005, i.e. h = √0.0005, ν = 0.01, each LP's
#: interior-point optimum without crossover (their MOSEK call; the optimum is degenerate), 50 particles,
#: Algorithm 3 with their candidates and uniform candidate modes, the prior spread 1 around x0, the true
#: positions as measurements, and every particle relabelled with the executed mode, its move kept.
_PRESETS = {
    DEFAULT: PipeSetup(
        training={"bandwidth": 0.01},
        filter={"n_particles": 200, **_AUTHORS_CANDIDATES},
        sensor={"std": 0.05, "outlier_std": 0.001},
    ),
    AUTHORS: PipeSetup(
        training={"bandwidth": 0.0005**0.5, "nu": 0.01, "solver": "interior"},
        filter={"n_particles": 50, **_AUTHORS_CANDIDATES, "propagation": "importance", "candidate_modes": "uniform",
                "init_spread": 1.0, "executed_mode": "relabel"},
        sensor=None,
    ),
}
PRESET_NAMES = tuple(_PRESETS)


def preset_setup(name: str) -> PipeSetup:
    """The set-up of preset ``name`` (a fresh copy)."""
    if name not in _PRESETS:
        raise ValueError(f"unknown pipe preset {name!r}; expected one of {PRESET_NAMES}")
    return copy.deepcopy(_PRESETS[name])


@dataclass(frozen=True)
class PipeExperiment:
    """One pipe experiment: its demonstrations, the fitted model, the filter and the closed-loop run."""

    demos: list[tuple[np.ndarray, np.ndarray]]
    model: HybridModel
    particle_filter: ParticleFilter
    run: ImitationRun
    fit_seconds: float


def run_experiment(setup: PipeSetup, points: Sequence[float] = DEFAULT_POINTS, seed: int = 0) -> PipeExperiment:
    """Demonstrations of the rule slowing at ``points``, the model fitted on them and the filter's imitation
    run (paper §4), all drawn from ``seed``."""
    rng = np.random.default_rng(seed)
    rule = DemonstratorRule(points=tuple(points))
    robot = PipeRobot()
    demos = generate_demonstrations(n_demos=setup.n_demos, n_steps=setup.n_steps, rule=rule, robot=robot, rng=rng)
    start = time.perf_counter()
    model = training.build_model(training.resolve_params(setup.training, preset=training.PAPER)).fit(demos)
    fit_seconds = time.perf_counter() - start
    particle_filter = ParticleFilter(model, GaussianMeasurement(), ALGORITHM_1.replace(**setup.filter), rng=seed)
    sensor = None if setup.sensor is None else GaussianMeasurement(**setup.sensor)
    run = imitate(particle_filter, rule, robot, sensor, setup.n_steps, rng)
    return PipeExperiment(demos, model, particle_filter, run, fit_seconds)

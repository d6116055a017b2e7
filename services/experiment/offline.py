"""The experiment's trial logic in-process (no Zenoh): the same trials the services run, for tests and tuning.

    from services.experiment import offline
    demos = offline.expert_demonstrations(course, n=10, seed=0)         # [(Z, C), ...] and their starts
    policies = offline.train(demos.pairs)                               # TrainedPolicies on a bundle of them
    starts = offline.trial_starts(course, 10, seed=0, avoid=demos.starts)
    trials = offline.run_trials(lambda: policies.make("bayes"), course, starts, seed=0)
    expert = offline.expert_trials(course, starts, seed=0)              # the scripted expert on the same starts
    offline.summarise(trials)                                           # one row of Table 1

A trial resets the simulator at its start pose and drives a fresh policy through the episode with the rule the
policy service uses (``shared.policy.EpisodePolicy``: it starts at the first measured pose in the mode the robot
stands in, HS, on the course's map for the Bayesian policy's step guard, then takes every step's measurement or
none, and its lag) until the plant reports an outcome: goal, collision, help (the policy answered -1) or timeout.
Trial i uses seeds spawned from ``seed``, so a call is reproducible. ``train`` fits the bundle the trainer would for the same request (shared/training.py: a preset,
by default the hexapod's, and overrides), so offline and service runs share one set of hyper-parameters.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from services.plant.sim import HexapodSim, rollout
from shared.policy import BayesConfig, EpisodePolicy, PolicyDecision, TrainedPolicies
from shared import gait
from shared.bundle import fit_bundle
from shared.course import Course, StartRegion
from shared.messages import GYM_OUTCOMES, OUTCOME_COLUMNS, OUTCOMES
from shared.operator import ExpertOperator
from shared.periodic import wrap_angle
from shared.robot import HEXAPOD, RobotSpec
from shared.training import resolve_params

#: the seed streams drawn from ``--seed``: demonstrations and trial starts never share one
DEMO_STREAM, START_STREAM, TRIAL_STREAM = 0, 1, 2
#: the outcomes of a successful run: the hexapod's goal, a Gymnasium plant's success (services/plant/gym.py)
SUCCESS_OUTCOMES = frozenset({"goal", GYM_OUTCOMES[0]})
#: the policy name of the scripted expert's trials, the row the policies are measured against
EXPERT = "expert"
#: a trial start closer than this (m, m, rad) on every axis to a demonstration's start is drawn again
SAME_START = (0.005, 0.005, 0.01)


@dataclass
class Trial:
    """One run of a policy. ``poses[k]`` is the k-th measured pose; step k (``modes[k]``) moves the robot from
    ``true_poses[k]`` to ``true_poses[k + 1]``; ``heights[k]`` is the gait height at pose k."""

    policy: str
    start: tuple[float, ...] | None  # None on a plant that draws its own start from the seed (GymPlant)
    outcome: str
    distance: float | None  # None on a plant without a path length (GymPlant)
    steps: int
    true_poses: np.ndarray | None  # None for a trial followed on the bus (only measurements travel)
    poses: np.ndarray
    heights: list[str]
    modes: list[int]
    decisions: list[PolicyDecision] = field(default_factory=list)
    #: the particles after each decision (Bayesian policy only), (N_p, 3) each
    particles: list[np.ndarray] = field(default_factory=list)
    #: the sum of the rewards (a Gymnasium plant's), None on the hexapod
    episode_return: float | None = None

    def to_dict(self) -> dict:
        """JSON-ready summary (no per-step arrays but the trajectory)."""
        summary = {
            "policy": self.policy,
            "start": None if self.start is None else [float(v) for v in self.start],
            "outcome": self.outcome,
            "distance": None if self.distance is None else round(float(self.distance), 4),
            "steps": int(self.steps),
        }
        if self.episode_return is not None:
            summary["return"] = round(float(self.episode_return), 4)
        return summary


@dataclass
class Demonstrations:
    pairs: list[tuple[np.ndarray, np.ndarray]]
    starts: list[tuple[float, float, float]]
    outcomes: list[str]


def _seeds(seed: int, stream: int, n: int) -> list[int]:
    return [int(s.generate_state(1)[0]) for s in np.random.SeedSequence([seed, stream]).spawn(n)]


def trial_seeds(seed: int, n: int) -> list[int]:
    """Seed of trial i (the plant's slip and mocap noise, and the policy's own stream), the same for every policy."""
    return _seeds(seed, TRIAL_STREAM, n)


def _seeds_of(starts: Sequence, seed: int, seeds: Sequence[int] | None) -> list[int]:
    """Trial i's seed: ``seeds[i]``, default ``trial_seeds(seed, len(starts))``; one per start."""
    seeds = trial_seeds(seed, len(starts)) if seeds is None else list(seeds)
    if len(seeds) != len(starts):
        raise ValueError(f"need one seed per start, got {len(seeds)} seeds for {len(starts)} starts")
    return seeds


def expert_demonstrations(course: Course | None, n: int, seed: int = 0, sim: HexapodSim | None = None,
                          personality: dict | None = None, expert=None, feedback: str = "measured") -> Demonstrations:
    """``n`` runs of the scripted expert (measured poses and commands, as the logger records them); the pairs
    hold only the successful runs, as the trainer's default selection does. ``personality`` overrides
    ``ExpertOperator`` settings (e.g. its judgement noise and blunder rate). ``expert``: another operator with
    ``reset(seed=)`` and ``act(pose, height) -> mode`` (a ``GymOperator`` on a ``GymPlant`` given as ``sim``;
    ``course`` is then unused), seeing the pose ``feedback`` names (``rollout``)."""
    sim = sim or HexapodSim(course)
    expert = expert or ExpertOperator(course, **(personality or {}))
    pairs, starts, outcomes = [], [], []
    for run_seed in _seeds(seed, DEMO_STREAM, n):
        expert.reset(seed=run_seed)
        run = rollout(sim, expert.act, seed=run_seed, feedback=feedback)  # teleop sees the mocap pose
        starts.append(tuple(float(v) for v in run.true_poses[0]))
        outcomes.append(run.outcome)
        if run.outcome in SUCCESS_OUTCOMES:
            pairs.append((run.measured_poses[:-1], run.modes))
    return Demonstrations(pairs, starts, outcomes)


def train(pairs: list[tuple[np.ndarray, np.ndarray]], config: BayesConfig = BayesConfig(), seed: int = 0,
          training: dict | None = None, preset: str | None = None, robot: RobotSpec = HEXAPOD) -> TrainedPolicies:
    """The policies of a bundle for ``robot`` fitted as the trainer fits one for the request ``training``
    (overrides of ``preset``, default the hexapod's; shared/training.py); ``seed`` seeds the GMM baseline. The
    demonstrations are named ``offline-<i>`` in the lineage."""
    params = resolve_params(training, preset, robot)
    bundle = fit_bundle(pairs, params, [f"offline-{i}" for i in range(len(pairs))], baseline_seed=seed, robot=robot)
    return TrainedPolicies(bundle, config=config)


def trial_starts(course: Course, n: int, seed: int, avoid: Sequence[Sequence[float]] = (),
                 region: StartRegion | None = None) -> list[tuple[float, ...]]:
    """``n`` start poses from ``region`` (default: the course's start region) on their own seed stream, none
    within ``SAME_START`` of a pose in ``avoid`` (the demonstrations' starts) and none where the robot would
    touch a wall or obstacle."""
    region = region or course.start
    rng = np.random.default_rng(np.random.SeedSequence([seed, START_STREAM]))
    avoid = np.asarray(avoid, dtype=float).reshape(-1, 3)
    starts: list[tuple[float, ...]] = []
    while len(starts) < n:
        pose = region.sample(rng)
        delta = np.abs(avoid - pose)
        delta[:, 2] = np.abs(wrap_angle(delta[:, 2]))
        if np.any(np.all(delta < SAME_START, axis=1)) or float(course.clearance(pose, "high")) <= 0.0:
            continue
        starts.append(tuple(float(v) for v in pose))
    return starts


def run_trials(
    policy_factory: Callable[[], object],
    course: Course | str | None,
    starts: Sequence[Sequence[float] | None],
    seed: int = 0,
    initial_mode: int = gait.HS,
    sim: HexapodSim | None = None,
    seeds: Sequence[int] | None = None,
) -> list[Trial]:
    """One trial per start pose with a fresh policy from ``policy_factory()`` each, on ``sim`` (default: a
    ``HexapodSim`` on ``course``; a ``GymPlant`` takes start None, drawn by the env from the trial's seed, and
    has no course); trial i is seeded with ``seeds[i]`` (default: ``trial_seeds(seed, len(starts))``)."""
    sim = sim or HexapodSim(course)
    seeds = _seeds_of(starts, seed, seeds)
    trials = []
    for start, trial_seed in zip(starts, seeds):
        policy = policy_factory()
        episode = EpisodePolicy(policy, initial_mode=initial_mode, seed=trial_seed, course=sim.course)
        decisions: list[PolicyDecision] = []
        particles: list[np.ndarray] = []

        def act(pose: np.ndarray | None, height: str) -> int:
            # the sim delivers every measurement latency_steps late (the reset pose on time), or none
            seq = len(decisions)
            measured_seq = None if pose is None else max(seq - sim.conditions.latency_steps, 0)
            executed = decisions[-1].mode if decisions else initial_mode
            decision = episode.on_pose(seq=seq, measurement=pose, measured_seq=measured_seq, mode=executed)
            if decision is None:
                raise RuntimeError(f"the policy gave pose {seq} no decision; the plant needs a command every step")
            decisions.append(decision)
            if hasattr(policy, "particles"):
                particles.append(policy.particles)
            return decision.mode

        run = rollout(sim, act, seed=trial_seed, start=start, feedback="measured")
        trials.append(_trial_of(run, getattr(policy, "kind", type(policy).__name__), start, decisions, particles))
    return trials


def _trial_of(run, policy: str, start, decisions: list | None = None, particles: list | None = None) -> Trial:
    """The ``Trial`` of a rollout ``run`` of ``policy`` from ``start`` (None: the plant drew it)."""
    return Trial(
        policy=policy, start=None if start is None else tuple(float(v) for v in start), outcome=run.outcome,
        distance=None if run.distance is None else float(run.distance), steps=len(run.modes),
        true_poses=run.true_poses, poses=run.measured_poses, heights=list(run.heights),
        modes=[int(m) for m in run.modes], decisions=decisions or [], particles=particles or [],
        episode_return=run.episode_return,
    )


def expert_trials(course: Course | str | None, starts: Sequence[Sequence[float] | None], seed: int = 0,
                  sim: HexapodSim | None = None, personality: dict | None = None,
                  seeds: Sequence[int] | None = None, expert=None) -> list[Trial]:
    """The scripted expert driving trial i from ``starts[i]`` on trial i's seed (``seeds[i]``, default
    ``trial_seeds(seed, len(starts))`` as ``run_trials``), through the plant faults of ``sim``: it sees the
    delivered measurement as the teleop does, and without one the last pose it had. The policies' yardstick on the
    same starts and faults (policy ``EXPERT``). ``expert``: another operator, as ``expert_demonstrations``
    takes one (a ``GymOperator`` on a ``GymPlant`` given as ``sim``, starts None)."""
    sim = sim or HexapodSim(course)
    expert = expert or ExpertOperator(sim.course, **(personality or {}))
    seeds = _seeds_of(starts, seed, seeds)
    trials = []
    for start, trial_seed in zip(starts, seeds):
        expert.reset(seed=trial_seed)
        run = rollout(sim, expert.act, seed=trial_seed, start=start, feedback="measured")
        trials.append(_trial_of(run, EXPERT, start))
    return trials


def subset_of(text: str, known, what: str) -> list[str]:
    """``"a,b"`` -> ``["a", "b"]``, each once, in order; ValueError naming the ``what`` that ``known`` has."""
    names = list(dict.fromkeys(part.strip() for part in text.split(",") if part.strip()))
    if not names or any(name not in known for name in names):
        raise ValueError(f"{what} must be a comma-separated subset of {list(known)}, got {text!r}")
    return names


def summarise(outcomes: Sequence[str], distances: Sequence[float]) -> dict:
    """One row of Table 1: runs per outcome and the mean distance (m) of successful and of failed runs
    (None when there is no such run)."""
    unknown = sorted(set(outcomes) - set(OUTCOMES))
    if unknown or len(outcomes) != len(distances):
        raise ValueError(f"need one distance per outcome and outcomes from {OUTCOMES}; got unknown {unknown}, "
                         f"{len(outcomes)} outcomes and {len(distances)} distances")
    row: dict = {column: sum(o == outcome for o in outcomes) for outcome, column in OUTCOME_COLUMNS.items()}
    success = [d for o, d in zip(outcomes, distances) if o == "goal"]
    failure = [d for o, d in zip(outcomes, distances) if o != "goal"]
    row["distance_success"] = round(float(np.mean(success)), 3) if success else None
    row["distance_failure"] = round(float(np.mean(failure)), 3) if failure else None
    return row


def summarise_trials(trials: Sequence[Trial]) -> dict:
    """Table 1's row of ``trials``: the hexapod's and the pipe's (``summarise``), or a Gymnasium task's
    (``summarise_gym_trials``) when they carry a return."""
    if trials and all(t.episode_return is not None for t in trials):
        return summarise_gym_trials(trials)
    return summarise([t.outcome for t in trials], [t.distance for t in trials])


def summarise_gym_trials(trials: Sequence[Trial]) -> dict:
    """One row of Table 1 on a Gymnasium task: runs per outcome (``GYM_OUTCOMES``) and the mean return of the
    successful and of the other runs (None when there is no such run)."""
    unknown = sorted({t.outcome for t in trials} - set(GYM_OUTCOMES))
    if unknown:
        raise ValueError(f"a Gymnasium trial's outcome is one of {GYM_OUTCOMES}, got {unknown}")
    row: dict = {outcome: sum(t.outcome == outcome for t in trials) for outcome in GYM_OUTCOMES}
    for name, chosen in (("return_success", [t for t in trials if t.outcome == "success"]),
                         ("return_other", [t for t in trials if t.outcome != "success"])):
        row[name] = round(float(np.mean([t.episode_return for t in chosen])), 2) if chosen else None
    return row

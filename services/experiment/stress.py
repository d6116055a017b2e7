"""Table 1 under stress: the same demonstrations and starts for every policy, one condition at a time.

    result = run_stress("default", ["nominal", "occluded"], runs=10, demos=10, seed=0)
    result["conditions"]["occluded"]["bayes"]      # {"success": 10, "collision": 0, "help": 0, "timeout": 0}

A condition changes one thing against ``nominal`` (10 expert demonstrations, the course's start region, the
plant's nominal sensing and slip):

=============  ===========================================================================================
``nominal``    nothing
``demos3``     3 demonstrations instead of ``--demos``
``mocap5x``    motion-capture noise ×5 (1 cm, 1 cm, 0.05 rad)
``slip2.5x``   slip ×2.5 (distance, lateral and heading stds)
``wide_start`` trial starts from the start region widened by 0.1 m on every side and 0.4 rad both ways
``occluded``   every overhead obstacle's footprint hides the robot from the motion capture
``dropout20``  20 % of the measurements lost at random
``sloppy``     the demonstrations come from noisier expert personalities (3× judgement noise and blunders)
=============  ===========================================================================================

Beside the policies, each condition reports the scripted expert (``expert``) driving the same starts through the
same plant faults, seeing the delivered measurement as the teleop does and, without one, the last pose it had: the
policies' success is read against it. Trials run in-process with the trial code of ``services.experiment.offline``, which the services run too (the
plant service takes the same ``PlantConditions``); ``bus_check`` runs one condition again over the real
services and says whether every trial ended the same way.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from services.clients import bus
from services.experiment import offline
from services.experiment.runner import imitator, router_serving_bundle, run_trial
from services.launcher import Supervisor, free_port
from services.plant.sim import HexapodSim, PlantConditions
from shared.policy import POLICY_KINDS, BayesConfig, TrainedPolicies
from shared.course import Course, StartRegion
from shared.messages import OUTCOME_COLUMNS

#: the expert personality of the ``sloppy`` condition: ExpertOperator settings (its defaults ×3)
SLOPPY_EXPERT = {"judgement_noise": 0.12, "blunder_rate": 0.12}
#: the row of the scripted expert in a stress result, beside the policies'
EXPERT = offline.EXPERT
#: how much ``wide_start`` widens the start region: metres on every side, radians both ways
WIDE_START = (0.1, 0.1, 0.4)


@dataclass(frozen=True)
class Condition:
    """What one stress condition changes."""

    description: str
    demos: int | None = None
    plant: PlantConditions = field(default_factory=PlantConditions)
    widen_start: tuple[float, float, float] | None = None
    expert: dict | None = None


CONDITIONS: dict[str, Condition] = {
    "nominal": Condition("nothing changed"),
    "demos3": Condition("3 demonstrations", demos=3),
    "mocap5x": Condition("motion-capture noise x5", plant=PlantConditions(mocap_noise_scale=5.0)),
    "slip2.5x": Condition("slip x2.5", plant=PlantConditions(slip_scale=2.5)),
    "wide_start": Condition("start region widened 0.1 m, 0.4 rad", widen_start=WIDE_START),
    "occluded": Condition("overhead obstacles occlude the motion capture", plant=PlantConditions(occlude_overhead=True)),
    "dropout20": Condition("20 % of measurements lost", plant=PlantConditions(dropout=0.2)),
    "sloppy": Condition("noisier expert personalities", expert=SLOPPY_EXPERT),
}


def widened(region: StartRegion, by: tuple[float, float, float]) -> StartRegion:
    dx, dy, dtheta = by
    return dataclasses.replace(region, x=(region.x[0] - dx, region.x[1] + dx), y=(region.y[0] - dy, region.y[1] + dy),
                               heading=(region.heading[0] - dtheta, region.heading[1] + dtheta))


def parse_conditions(text: str) -> list[str]:
    """``"nominal,occluded"`` -> ``["nominal", "occluded"]``; ValueError naming an unknown one."""
    return offline.subset_of(text, CONDITIONS, "conditions")


def demonstration_set(name: str, demos: int) -> tuple[int, tuple]:
    """What condition ``name``'s demonstrations are: (how many, the expert's personality as sorted items);
    conditions with the same set share one fit."""
    condition = CONDITIONS[name]
    return condition.demos or demos, tuple(sorted((condition.expert or {}).items()))


@dataclass
class Setup:
    """What the trials of one condition run on: the demonstrations, the policies fitted on them, the starts, the
    plant, and the expert personality (ExpertOperator settings) the demonstrations came from."""

    demonstrations: offline.Demonstrations
    policies: TrainedPolicies
    starts: list[tuple[float, ...]]
    plant: PlantConditions
    expert: dict | None = None


def setup(course: Course, name: str, runs: int, demos: int, seed: int, config: BayesConfig = BayesConfig(),
          fitted: dict | None = None, note: Callable[[str], None] | None = None) -> Setup:
    """The set-up of condition ``name``; ``fitted`` caches fitted policies by demonstration set (the conditions
    that keep the nominal demonstrations share one fit); ``note`` hears of each fit before it starts."""
    condition = CONDITIONS[name]
    key = demonstration_set(name, demos)
    n_demos = key[0]
    fitted = {} if fitted is None else fitted
    if key not in fitted:
        if note:
            note(f"{name}: {n_demos} expert demonstrations, then the model and its baselines fitted on them")
        shown = offline.expert_demonstrations(course, n=n_demos, seed=seed, personality=condition.expert)
        if not shown.pairs:
            raise RuntimeError(f"no demonstration of {name!r} reached the goal on {course.name!r}")
        fitted[key] = (shown, offline.train(shown.pairs, config=config, seed=seed))
    shown, policies = fitted[key]
    region = widened(course.start, condition.widen_start) if condition.widen_start else None
    starts = offline.trial_starts(course, runs, seed, avoid=shown.starts, region=region)
    return Setup(shown, policies, starts, condition.plant, condition.expert)


def condition_trials(course: Course, ready: Setup, seed: int, policies: tuple[str, ...],
                     on_cell: Callable[[str, list[offline.Trial], float], None] | None = None
                     ) -> dict[str, list[offline.Trial]]:
    """Every policy's trials on a condition's set-up, in-process; ``on_cell(policy, trials, seconds)`` after each
    policy's."""
    sim = HexapodSim(course, conditions=ready.plant)
    found = {}
    for kind in policies:
        clock = time.monotonic()
        found[kind] = offline.run_trials(lambda kind=kind: ready.policies.make(kind), course, ready.starts, seed=seed,
                                         sim=sim)
        if on_cell:
            on_cell(kind, found[kind], time.monotonic() - clock)
    return found


def expert_trials(course: Course, ready: Setup, seed: int) -> list[offline.Trial]:
    """The scripted expert (the personality the condition's demonstrations came from) on a condition's starts,
    through its plant faults: the ``expert`` row the policies are measured against."""
    return offline.expert_trials(course, ready.starts, seed=seed, sim=HexapodSim(course, conditions=ready.plant),
                                 personality=ready.expert)


def run_stress(course: Course, conditions: list[str], runs: int = 10, demos: int = 10, seed: int = 0,
               policies: tuple[str, ...] = POLICY_KINDS, config: BayesConfig = BayesConfig(),
               progress: Callable[[str], None] | None = None, course_source: str | None = None) -> dict:
    """Outcome counts per condition and policy, and of the scripted expert on the same starts and faults (``expert``,
    last), with each trial's outcome; JSON-ready. ``course_source`` is how the course was named (a shipped name or
    a path), reported as ``course``. ``progress`` gets a line before each fit and after each cell (a condition's
    trials of one policy, or of the expert)."""
    _check_policies(policies)
    fitted: dict = {}
    table: dict[str, dict] = {}
    trials: dict[str, dict] = {}
    cells, done = len(conditions) * (len(policies) + 1), 0
    for name in conditions:
        def on_cell(kind: str, runs_of: list[offline.Trial], seconds: float, name: str = name) -> None:
            nonlocal done
            done += 1
            if progress:
                counts = _counts(runs_of)
                progress(f"cell {done}/{cells}: {name} {kind}: {counts['success']}/{counts['collision']}/"
                         f"{counts['help']}/{counts['timeout']} (success/collision/help/timeout), {seconds:.0f} s")

        ready = setup(course, name, runs, demos, seed, config, fitted, note=progress)
        found = condition_trials(course, ready, seed, policies, on_cell)
        clock = time.monotonic()
        found[EXPERT] = expert_trials(course, ready, seed)
        on_cell(EXPERT, found[EXPERT], time.monotonic() - clock)
        table[name] = {kind: _counts(runs_of) for kind, runs_of in found.items()}
        trials[name] = {kind: [t.to_dict() for t in runs_of] for kind, runs_of in found.items()}
    return {"course": course_source or course.name, "runs": runs, "demos": demos, "seed": seed,
            "conditions": table, "trials": trials}


def bus_check(course: Course, course_source: str, name: str, runs: int = 10, demos: int = 10, seed: int = 0,
              policies: tuple[str, ...] = POLICY_KINDS, config: BayesConfig = BayesConfig(),
              trial_timeout: float = 120.0, progress: Callable[[str], None] | None = None) -> dict:
    """Condition ``name`` in-process and over the real services (a router, one plant per policy started with the
    condition's settings, a policy process given the same bundle over the bus): the outcomes of both and
    whether every trial ended the same way after the same number of steps. ``progress`` gets a line per step."""
    _check_policies(policies)
    tell = progress or (lambda text: None)
    ready = setup(course, name, runs, demos, seed, config, note=lambda text: tell(f"bus check: {text}"))
    in_process = condition_trials(course, ready, seed, policies)
    tell(f"bus check: {name} in-process done; starting a router, {len(policies)} plant(s) and a policy")
    seeds = offline.trial_seeds(seed, runs)
    model_id = f"stress-{seed}"
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    plant_env = {f"MIMIC_{key.upper()}": str(value).lower() if isinstance(value, bool) else str(value)
                 for key, value in dataclasses.asdict(ready.plant).items()}
    policy_map = ",".join(f"{imitator('stress', kind)}={kind}" for kind in policies)
    over_bus: dict[str, list[offline.Trial]] = {}
    with contextlib.ExitStack() as stack:
        secrets, session = router_serving_bundle(stack, endpoint, "stress", model_id,
                                                 ready.policies.bundle.to_bytes(),
                                                 [imitator("stress", kind) for kind in policies])
        env = {"MIMIC_COURSE": course_source, "MIMIC_POLICY": "off", "MIMIC_POLICY_MAP": policy_map,
               "MIMIC_MODEL_ID": model_id, "MIMIC_BAYES_CONFIG": json.dumps(config.to_dict()), **plant_env}
        groups = [stack.enter_context(Supervisor(endpoint, "stress", Path("."), extra_env=env, echo=False,
                                                 secrets=secrets))]
        groups[0].start(["policy"])
        for kind in policies:
            group = stack.enter_context(Supervisor(endpoint, imitator("stress", kind), Path("."), extra_env=env,
                                                   echo=False, secrets=secrets))
            group.start(["plant"])
            groups.append(group)
        for group in groups:
            group.wait_alive(timeout=120.0)
        bus.wait_for_policy_model(session, "stress", model_id)
        for kind in policies:
            over_bus[kind] = [run_trial(session, imitator("stress", kind), kind, course_source, start, trial_seed,
                                        trial_timeout) for start, trial_seed in zip(ready.starts, seeds)]
            tell(f"bus check: {name} {kind} over the services: {'/'.join(map(str, _counts(over_bus[kind]).values()))}")
    same = all(a.outcome == b.outcome and a.steps == b.steps
               for kind in policies for a, b in zip(in_process[kind], over_bus[kind]))
    return {"condition": name, "identical": same,
            "in_process": {kind: _counts(found) for kind, found in in_process.items()},
            "over_services": {kind: _counts(found) for kind, found in over_bus.items()}}


def _check_policies(policies: tuple[str, ...]) -> None:
    unknown = sorted(set(policies) - set(POLICY_KINDS))
    if unknown or not policies:
        raise ValueError(f"policies must be some of {POLICY_KINDS}, got {list(policies)}")


def _counts(trials: list[offline.Trial]) -> dict[str, int]:
    row = offline.summarise_trials(trials)
    return {column: row[column] for column in OUTCOME_COLUMNS.values()}

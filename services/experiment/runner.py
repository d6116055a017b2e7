"""The paper's Table 1 over the real services: demonstrate, train through the REST API, imitate, count.

    result = run_experiment(ExperimentOptions(course="default", runs=10, demos=10))       # mimic experiment
    result["table"]["bayes"]       # {"success": 9, "collision": 0, "help": 1, "timeout": 0, ...}
    result = run_evaluation(EvaluationOptions(model_id="hm-..."))                          # mimic evaluate

``run_experiment`` starts everything itself (children of this process, on a free loopback port, via
``services.launcher.Supervisor``): router, plant, logger and teleop for robot ``hex1`` (the expert's
demonstrations) and the trainer (REST on a free port), then the evaluation processes; steps:

1. demonstrations: the distinct usable ones of this course the trainer lists (``GET /v1/demos``) are reused; the
   missing ones are recorded over the bus (``services.clients.bus``), back to back, with plant seeds the course
   was not recorded with yet (from ``seed`` on: ``shared.demos.next_seeds``);
2. training: ``POST /v1/training-jobs`` with those demo ids and only the overrides the user gave (the trainer's
   default preset does the rest), polled until it succeeds, its progress on stderr;
3. evaluation, as ``run_evaluation`` does it for a model trained earlier: one plant per evaluated policy for robot
   ``hex1-<policy>`` and a policy process pinned to the model, driving those by its ``policy_map``; every policy
   from the same start poses (``offline.trial_starts``: the start region, on a seed stream the demonstrations do
   not use, away from their starts), plant seed of trial i the same for every policy; each trial is recorded by
   its plant's logger (a trial the logger went away during, or left unfinished, is run again once it is back; one
   still unrecorded is listed in ``missing_recordings``, and ``mimic evaluate`` exits 1);
4. Fig. 8: the first Bayesian trial replayed in-process (``offline.run_trials`` with the model's bundle, fetched
   over REST, and the same start and seeds) to draw its particles, which do not travel on the bus.

Everything arrives over the bus or the trainer's REST API: the runner reads no service's files.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import zenoh

from services.clients import bus
from services.clients.trainer import TrainerClient
from services.courses import load_course
from services.experiment import figures, offline
from services.launcher import Supervisor, free_port
from services.plant.pipe import PIPE_COURSE
from services.security.local import SECRETS_SUBDIR, LocalSecrets, throwaway_secrets
from services.security.signing import fresh_sequence
from shared.policy import POLICY_KINDS, BayesConfig, PolicyDecision, TrainedPolicies
from services.zenoh_util import client_config
from shared import demos, keys
from shared.bundle import ModelBundle
from shared.course import Course
from shared.robot import HEXAPOD, PIPE, RobotSpec, gym_env_id


@dataclass
class EvaluationOptions:
    """What ``mimic evaluate`` runs: trials of a trained model over services already running on ``endpoint``
    (a router, the trainer at ``trainer_url``); it starts the evaluation plants and policy itself."""

    model_id: str = ""
    #: None: the course the model was trained on (its record names it; "default" for a record that does not)
    course: str | None = None
    runs: int = 10
    policies: tuple[str, ...] = POLICY_KINDS
    seed: int = 0
    out: Path = Path("out/evaluate")
    endpoint: str = "tcp/127.0.0.1:7447"
    trainer_url: str = "http://127.0.0.1:8000"
    #: the running services' data directory: trials are recorded under it, and its ``secrets`` (``mimic up`` makes
    #: them) are the bus credentials; no secrets there: an open bus
    data: Path = Path("data")
    robot: str = "hex1"
    verbose: bool = False
    trial_timeout: float = 120.0
    #: overrides of ``BayesConfig`` fields (the policy service's and the Fig. 8 replay's)
    bayes_config: dict = field(default_factory=dict)


@dataclass
class ExperimentOptions:
    """What ``mimic experiment`` runs (its command-line options) and the time limits it allows."""

    course: str = "default"
    runs: int = 10
    demos: int = 10
    policies: tuple[str, ...] = POLICY_KINDS
    seed: int = 0
    out: Path = Path("out/experiment")
    data: Path = Path("data")
    robot: str = "hex1"
    verbose: bool = False
    trial_timeout: float = 120.0
    training_timeout: float = 600.0
    bayes_config: dict = field(default_factory=dict)
    #: what the training request sets besides the demonstrations (e.g. {"preset": "paper"}); {} = the trainer's
    #: default preset (shared/training.py)
    training: dict = field(default_factory=dict)
    #: the robot the plants simulate: "hexapod" on ``course``, "pipe" (paper §4) on its one course, or
    #: "gym:<env id>", a Gymnasium env (its one course is the env id; ``mimic[gym]``)
    robot_spec: str = "hexapod"
    #: a Gymnasium robot's expert, ``module:function`` or ``path/to/file.py:function`` (None: the shipped one)
    expert: str | None = None
    #: a Gymnasium episode succeeds at this return (None: the env spec's ``reward_threshold``)
    success_return: float | None = None

    def robot_env(self) -> dict[str, str]:
        """The settings every plant and teleop of the stack takes for the robot (``MIMIC_<NAME>``): its plants
        must name one description, and a Gymnasium env's default widths come from its expert's runs."""
        env = {"MIMIC_ROBOT_SPEC": self.robot_spec}
        if self.expert is not None:
            env["MIMIC_EXPERT"] = self.expert
        if self.success_return is not None:
            env["MIMIC_SUCCESS_RETURN"] = repr(float(self.success_return))
        return env


def robot_course(robot_spec: str, course: str) -> str:
    """The course the plants of ``robot_spec`` run: the hexapod's ``course`` (a bad one fails here), the pipe's
    one course, a Gymnasium env's id; ValueError for another course named for a robot with only one."""
    only = PIPE_COURSE if robot_spec == PIPE.name else gym_env_id(robot_spec)
    if only is None:
        load_course(course)
        return course
    if course not in ("default", only):
        raise ValueError(f"the {robot_spec} robot runs course {only!r} only, not {course!r}")
    return only


def progress(text: str) -> None:
    sys.stderr.write(f"mimic: {text}\n")
    sys.stderr.flush()


def imitator(robot: str, kind: str) -> str:
    """Robot id of the plant a policy kind is evaluated on."""
    return keys.validate_robot(f"{robot}-{kind}")


def fresh_robot(robot: str) -> str:
    """Robot id of ``mimic improve``'s plant that no policy drives (``--compare``)."""
    return keys.validate_robot(f"{robot}-fresh")


def stack_robots(robot: str) -> list[str]:
    """Every robot a stack on ``robot`` runs plants for: its own, one imitator per policy kind (evaluate) and the
    fresh one of improve; their logins (services/security/roles.py) must be made before the router starts."""
    return [keys.validate_robot(robot), *(imitator(robot, kind) for kind in POLICY_KINDS), fresh_robot(robot)]


def _check(policies: tuple[str, ...], runs: int) -> None:
    unknown = sorted(set(policies) - set(POLICY_KINDS))
    if unknown or not policies:
        raise ValueError(f"policies must be some of {POLICY_KINDS}, got {list(policies)}")
    if runs < 1:
        raise ValueError(f"--runs must be at least 1, got {runs}")


def router_serving_bundle(stack: contextlib.ExitStack, endpoint: str, robot: str, model_id: str, bundle: bytes,
                          robots: list[str], verbose: bool = False) -> tuple[LocalSecrets, zenoh.Session]:
    """A router on ``endpoint`` secured with throw-away secrets with logins for the plants of ``robots``, and this
    process standing in for the trainer: it signs ``bundle`` and serves it as the trainer role while ``stack`` is
    open (for models fitted in-process). Returns the secrets and this process's own session (role
    ``experiment``)."""
    secrets = throwaway_secrets(stack, robots)
    router = stack.enter_context(Supervisor(endpoint, robot, Path("."), echo=verbose, secrets=secrets))
    router.start(["router"])
    router.wait_alive(timeout=60.0)
    session = stack.enter_context(zenoh.open(client_config([endpoint], wait_seconds=30.0, auth=router.client_auth)))
    publisher = stack.enter_context(zenoh.open(client_config([endpoint], wait_seconds=30.0,
                                                             auth=secrets.auth("trainer"))))
    signed = secrets.signer().sign(model_id, bundle, fresh_sequence())
    stack.enter_context(bus.serve_bundle(publisher, model_id, signed))
    return secrets, session


# ---------------------------------------------------------------------------------------------- demonstrations


def course_demos(trainer: TrainerClient, robot: str, course: str) -> list[dict]:
    """The distinct usable demonstrations of ``course`` by ``robot`` the trainer lists, oldest first (a repeat of
    an earlier one, which the trainer would leave out, is left out: ``shared.demos.drop_duplicates``)."""
    usable = [d for d in trainer.demos() if d["usable"] and d["course"] == course and d["robot"] == robot]
    kept, _ = demos.drop_duplicates(demos.Candidate(d["id"], d["course"], d["seed"], d.get("digest"), d["kind"])
                                    for d in usable)
    return [d for d in usable if d["id"] in set(kept)]


def ensure_demos(session: zenoh.Session, trainer: TrainerClient, options: ExperimentOptions) -> list[dict]:
    """The first ``options.demos`` usable demonstrations of the course, recording the missing ones with seeds the
    course was not recorded with yet (from ``options.seed`` on)."""
    found = course_demos(trainer, options.robot, options.course)
    missing = options.demos - len(found)
    if missing > 0:
        progress(f"{len(found)} demonstration(s) of {options.course!r} found; recording {missing}")
        seeds = demos.next_seeds(bus.recorded_seeds(trainer.demos(), options.robot, options.course), missing,
                                 at_least=options.seed)
        results = bus.record_demonstrations(session, options.robot, options.course, seeds, timeout=300.0)
        bus.locate_files(session, options.robot, results)  # until the logger has closed every file
        found = course_demos(trainer, options.robot, options.course)
    else:
        progress(f"using {options.demos} recorded demonstration(s) of {options.course!r}")
    if not found:
        raise RuntimeError("no successful demonstration to train on")
    return found[: options.demos]


# ---------------------------------------------------------------------------------------------- trials


def run_trial(session: zenoh.Session, robot: str, kind: str, course: str, start, seed: int,
              timeout: float) -> offline.Trial:
    """One episode of ``robot`` from ``start``, driven by the policy service, as an ``offline.Trial``. A trial
    whose plant went away is run again from the same start and seed once the plant is back (twice at most)."""
    return _trial(_run_episode(session, robot, kind, course, start, seed, timeout, ("plant",)), kind, start)


#: attempts at a recorded trial whose recording is lost after its outcome (the logger died before closing it)
RECORDING_ATTEMPTS = 2
#: seconds the robot's logger has to come back before a recorded trial (a supervisor restarts it)
LOGGER_WAIT_SECONDS = 60.0


def run_recorded_trial(session: zenoh.Session, robot: str, kind: str, course: str, start, seed: int,
                       timeout: float) -> tuple[offline.Trial, str | None]:
    """``run_trial`` with the robot's logger recording it: the logger is waited for before the trial starts, a
    trial it went away during is run again once it is back, and one whose file it did not finish is run again
    (``RECORDING_ATTEMPTS`` in all). Returns the trial and its recording's path, None when it was not recorded."""
    for attempt in range(RECORDING_ATTEMPTS):
        bus.wait_for_service(session, robot, "logger", LOGGER_WAIT_SECONDS)
        log = _run_episode(session, robot, kind, course, start, seed, timeout, ("plant", "logger"))
        located = [{"episode": log.episode}]
        bus.locate_files(session, robot, located)
        if located[0]["file"] is not None:
            return _trial(log, kind, start), located[0]["file"]
        progress(f"{kind} trial on {robot}: the logger holds no finished recording of episode {log.episode}"
                 + ("; running it again" if attempt + 1 < RECORDING_ATTEMPTS else ""))
    return _trial(log, kind, start), None


def _run_episode(session: zenoh.Session, robot: str, kind: str, course: str, start, seed: int, timeout: float,
                 needs: tuple[str, ...]) -> bus.EpisodeLog:
    return bus.run_episode_until_done(
        session, robot, course, start=start, seed=seed, timeout=timeout, needs=needs,
        on_lost=lambda error: progress(f"{kind} trial on {robot}: {error}; running it again once it is back"))


def _trial(log: bus.EpisodeLog, kind: str, start) -> offline.Trial:
    poses = log.measured_poses()
    commands = {c.pose_seq: c for c in log.commands}
    decisions = [
        PolicyDecision(commands[b.pose_seq].mode, dict(b.mode_probabilities), max(b.mode_probabilities.values()),
                       b.mean, b.spread)
        for b in sorted(log.beliefs, key=lambda b: b.pose_seq) if b.pose_seq in commands
    ]
    outcome = log.outcome
    gym_outcome = outcome.detail.get("gym_outcome")  # a Gymnasium plant's: its outcome and return, no distance
    return offline.Trial(
        policy=kind, start=None if start is None else tuple(float(v) for v in start),
        outcome=outcome.kind if gym_outcome is None else gym_outcome,
        distance=float(outcome.detail.get("distance", 0.0)) if gym_outcome is None else None,
        steps=int(outcome.detail.get("steps", 0)), true_poses=None,
        poses=np.array([p.state if p.state is not None else (p.x, p.y, p.theta) for p in poses]),
        heights=[p.height for p in poses], modes=[p.mode for p in poses[1:]], decisions=decisions,
        episode_return=None if gym_outcome is None else float(outcome.detail["return"]),
    )


def _start_evaluation(stack: contextlib.ExitStack, endpoint: str, robot: str, course: str,
                      policies: tuple[str, ...], model_id: str | None, bayes_config: dict, verbose: bool,
                      data: Path, secrets: LocalSecrets | None, robot_env: dict | None = None) -> None:
    """One plant and one logger per policy kind (robot ``<robot>-<kind>``: every trial is recorded in ``data``)
    and a policy process driving them; ``model_id`` pins the policy to that model (None: it follows the newest)."""
    policy_map = ",".join(f"{imitator(robot, kind)}={kind}" for kind in policies)
    env = {"MIMIC_COURSE": course, "MIMIC_POLICY": "off", "MIMIC_POLICY_MAP": policy_map,
           "MIMIC_BAYES_CONFIG": json.dumps(bayes_config), **(robot_env or {})}
    if model_id is not None:
        env["MIMIC_MODEL_ID"] = model_id
    groups = [stack.enter_context(Supervisor(endpoint, robot, data, extra_env=env, echo=verbose, restart=True,
                                             secrets=secrets))]
    groups[0].start(["policy"])
    for kind in policies:
        group = stack.enter_context(Supervisor(endpoint, imitator(robot, kind), data, extra_env=env,
                                               echo=verbose, restart=True, secrets=secrets))
        group.start(["plant", "logger"])
        groups.append(group)
    for group in groups:
        group.wait_alive(timeout=120.0)


def evaluate(session: zenoh.Session, trainer: TrainerClient, model_id: str, course_name: str, runs: int,
             policies: tuple[str, ...], seed: int, robot: str, out: Path, config: BayesConfig,
             trial_timeout: float) -> dict:
    """Table 1 of ``model_id`` over the bus (the evaluation plants and policy already up); the JSON-ready result
    with its trials and figures, also written to ``out/result.json``. A robot without a map (its description has no
    step guard) has no course to draw: no figures; on the pipe's course every trial starts at the pipe's start,
    a Gymnasium env draws its own from the plant seed (the seeds differ)."""
    bus.wait_for_policy_model(session, robot, model_id)
    progress(f"model {model_id} loaded by the policy")
    record = trainer.model(model_id)
    mapless = not RobotSpec.from_dict(record["robot_spec"]).step_guard  # a robot that knows no map of its course
    course = None if mapless else load_course(course_name)
    listed = {d["id"]: d for d in trainer.demos()}
    demo_starts = [tuple(listed[i]["start"]) for i in record["demos"] if listed.get(i, {}).get("start")]
    if not mapless:
        starts = offline.trial_starts(course, runs, seed, avoid=demo_starts)
    else:
        starts = [(0.0, 0.0, 0.0) if course_name == PIPE_COURSE else None] * runs
    seeds = offline.trial_seeds(seed, runs)
    trials: dict[str, list[offline.Trial]] = {}
    recordings: dict[str, list[str | None]] = {}
    for kind in policies:
        trials[kind], recordings[kind] = [], []
        for i, (start, trial_seed) in enumerate(zip(starts, seeds)):
            trial, recording = run_recorded_trial(session, imitator(robot, kind), kind, course_name, start,
                                                  trial_seed, trial_timeout)
            trials[kind].append(trial)
            recordings[kind].append(recording)
            reached = f"{trial.distance:.2f} m" if trial.episode_return is None else f"return {trial.episode_return:.1f}"
            progress(f"{kind} trial {i + 1}/{runs}: {trial.outcome} after {trial.steps} steps, {reached}"
                     + ("" if recording else "; NOT RECORDED"))

    out = Path(out)
    figure_paths = [] if mapless else [figures.trajectories(course, trials, out / "trajectories.png")]
    replay_identical = None
    if "bayes" in trials and not mapless:
        path, replay_identical = _replay_figure(course, trainer.bundle(model_id), trials["bayes"][0], seeds[0], out,
                                                config)
        figure_paths.append(path)
    result = {
        "course": course_name,
        "robot_spec": record["robot_spec"]["name"],
        "table": {kind: offline.summarise_trials(runs) for kind, runs in trials.items()},
        "model_id": model_id,
        "model_demos": record["demos"],
        "bayes_config": config.to_dict(),
        "figures": figure_paths,
        #: whether the in-process replay drawn in Fig. 8 took exactly the bus trial's commands
        "replay_identical": replay_identical,
        "starts": [None if s is None else list(s) for s in starts],
        "trials": {kind: [t.to_dict() for t in runs] for kind, runs in trials.items()},
        #: each trial's recording in the data directory (None: the logger did not record it)
        "recordings": recordings,
        "missing_recordings": missing_recordings(recordings),
    }
    return result


def missing_recordings(recordings: dict[str, list[str | None]]) -> list[str]:
    """``["bayes trial 2", ...]``: the trials the logger did not record."""
    return [f"{kind} trial {i + 1}" for kind, files in recordings.items()
            for i, path in enumerate(files) if path is None]


def _replay_figure(course: Course, blob: bytes, trial: offline.Trial, seed: int, out: Path,
                   config: BayesConfig) -> tuple[str, bool]:
    """Fig. 8 from an in-process replay of a Bayesian trial (same bundle, start and seeds as on the bus); returns
    the figure's path and whether the replay took exactly the bus trial's commands."""
    policies = TrainedPolicies(ModelBundle.from_bytes(blob), config=config)
    replay = offline.run_trials(lambda: policies.make("bayes"), course, [trial.start], seeds=[seed])[0]
    same = replay.modes == trial.modes and replay.outcome == trial.outcome
    note = " (replay of bus trial 1: identical)" if same else f" (replay; bus trial 1: {trial.outcome}, {trial.steps} steps)"
    path = figures.belief_along_path(course, replay, out / "bayes_particles.png", note=note,
                                     help_threshold=config.filter.help_threshold)
    return path, same


def _write(result: dict, out: Path) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    (out / "result.json").write_text(json.dumps(result, indent=1))
    return result


# ---------------------------------------------------------------------------------------------- the whole jobs


def run_evaluation(options: EvaluationOptions) -> dict:
    """Trials of a model trained earlier, over the running router and trainer; returns the JSON-ready result."""
    _check(options.policies, options.runs)
    if options.course is not None:
        load_course(options.course)  # a bad course fails here, before any process starts
    config = BayesConfig.from_dict(options.bayes_config)
    clock = time.monotonic()
    secrets = LocalSecrets.load_if_made(options.data / SECRETS_SUBDIR)
    trial_robots = [imitator(options.robot, kind) for kind in options.policies]
    unknown = [] if secrets is None else [robot for robot in trial_robots if robot not in secrets.robots]
    if unknown:  # the running router would refuse their plants
        raise RuntimeError(f"the secrets in {options.data / SECRETS_SUBDIR} have no plant login for {unknown}: "
                           f"start `mimic up --robot {options.robot} --data {options.data}` again (it makes them)")
    with contextlib.ExitStack() as stack:
        trainer = stack.enter_context(TrainerClient(options.trainer_url, on_retry=progress,
                                                    token=None if secrets is None else secrets.trainer_token))
        trainer.wait_healthy(timeout=10.0)
        trained_on = trainer.model(options.model_id).get("course")  # an unknown model fails here
        if options.course is None:
            options = dataclasses.replace(options, course=trained_on or "default")
            load_course(options.course)
            progress(f"evaluating on {options.course!r}, the course model {options.model_id} was trained on")
        elif trained_on and trained_on != options.course:
            progress(f"warning: model {options.model_id} was trained on {trained_on!r}, evaluated on "
                     f"{options.course!r}")
        progress(f"starting the evaluation plants and a policy pinned to {options.model_id} on {options.endpoint}")
        _start_evaluation(stack, options.endpoint, options.robot, options.course, options.policies,
                          options.model_id, options.bayes_config, options.verbose, options.data, secrets)
        auth = None if secrets is None else secrets.auth("experiment")
        session = stack.enter_context(zenoh.open(client_config([options.endpoint], wait_seconds=30.0, auth=auth)))
        result = evaluate(session, trainer, options.model_id, options.course, options.runs, options.policies,
                          options.seed, options.robot, options.out, config, options.trial_timeout)
    result["seconds"] = round(time.monotonic() - clock, 1)
    return _write(result, Path(options.out))


def run_experiment(options: ExperimentOptions) -> dict:
    """Record, train and evaluate; returns the JSON-ready result (Table 1, demos, model id, figures, trials)."""
    _check(options.policies, options.runs)
    if options.demos < 1:
        raise ValueError(f"--demos must be at least 1, got {options.demos}")
    options = dataclasses.replace(options, course=robot_course(options.robot_spec, options.course))
    config = BayesConfig.from_dict(options.bayes_config)
    clock = time.monotonic()
    endpoint, trainer_port = f"tcp/127.0.0.1:{free_port()}", free_port()
    with contextlib.ExitStack() as stack:
        progress(f"starting the services on {endpoint} (trainer on port {trainer_port})")
        env = {"MIMIC_COURSE": options.course, "MIMIC_PORT": str(trainer_port), **options.robot_env()}
        # `mimic view --data` can log in; the logins of every plant this stack runs
        secrets = LocalSecrets.load_or_create(options.data / SECRETS_SUBDIR, stack_robots(options.robot))
        main = stack.enter_context(Supervisor(endpoint, options.robot, options.data, extra_env=env,
                                              echo=options.verbose, restart=True, secrets=secrets))
        main.start(["router"])
        main.wait_alive(timeout=60.0)
        main.start(["plant", "logger", "teleop", "trainer"])
        main.wait_alive(timeout=120.0)
        session = stack.enter_context(zenoh.open(client_config([endpoint], wait_seconds=30.0, auth=main.client_auth)))
        trainer = stack.enter_context(TrainerClient(f"http://127.0.0.1:{trainer_port}", token=main.trainer_token,
                                                    on_retry=progress))
        trainer.wait_healthy()
        progress(f"services up after {time.monotonic() - clock:.0f} s")

        used = ensure_demos(session, trainer, options)
        request = {"demos": [d["id"] for d in used], **options.training}
        if options.robot_spec != HEXAPOD.name:
            request["robot_spec"] = options.robot_spec
        progress(f"training on {len(used)} demonstration(s) through the trainer's REST API")
        model_id = trainer.train(request, timeout=options.training_timeout, progress=progress)
        progress(f"model {model_id} trained ({time.monotonic() - clock:.0f} s)")
        _start_evaluation(stack, endpoint, options.robot, options.course, options.policies, model_id,
                          options.bayes_config, options.verbose, options.data, secrets, options.robot_env())
        result = evaluate(session, trainer, model_id, options.course, options.runs, options.policies, options.seed,
                          options.robot, options.out, config, options.trial_timeout)
    result["demos"] = [{"id": d["id"], "steps": d["steps"], "start": d["start"], "seed": d["seed"]} for d in used]
    result["training"] = request
    result["seconds"] = round(time.monotonic() - clock, 1)
    return _write(result, Path(options.out))

"""The paper's Table 1 over the real services: demonstrate, train through the REST API, imitate, count.

    result = run_experiment(ExperimentOptions(course="default", runs=10, demos=10))
    result["table"]["bayes"]       # {"success": 9, "collision": 0, "help": 1, "timeout": 0, ...}

Processes (children of this one, on a free loopback port, via ``services.launcher.Supervisor``): router, plant,
logger and teleop for robot ``hex1`` (the expert's demonstrations), the trainer (REST on a free port) and the
policy, plus one plant per evaluated policy for robot ``hex1-<policy>``; the policy process drives those by its
``policy_map`` and leaves ``hex1`` to the teleop. Steps:

1. demonstrations: the complete, successful ones of this course already in the data dir are reused; the missing
   ones are recorded (``services.commands.record``), plant seeds ``seed + i``;
2. training: ``POST /v1/training-jobs`` with those demo ids and ``offline.TRAINING``, polled until it succeeds;
   the policy receives the model over Zenoh (its stats name the model id);
3. trials: every policy from the same start poses (``offline.trial_starts``: the start region, on a seed stream
   the demonstrations do not use), plant seed of trial i the same for every policy;
4. Fig. 8: the first Bayesian trial replayed in-process (``offline.run_trials`` with the same model, start and
   seeds) to draw its particles, which do not travel on the bus; the replay's outcome is compared.
"""

from __future__ import annotations

import json
import socket
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from services.experiment import figures, offline
from services.policy.policies import POLICY_KINDS, BayesConfig, PolicyDecision, TrainedPolicies
from shared import demos, keys, messages
from shared.course import Course


#: seconds without a command after an episode's outcome before the next episode starts
SETTLE = 0.2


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
    #: overrides of ``BayesConfig`` fields (the policy service's and the Fig. 8 replay's)
    bayes_config: dict = field(default_factory=dict)
    #: overrides of the training request ``offline.TRAINING`` (e.g. {"bandwidth": [0.03, 0.03, 0.08]})
    training: dict = field(default_factory=dict)


def progress(text: str) -> None:
    sys.stderr.write(f"mimic experiment: {text}\n")
    sys.stderr.flush()


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def imitator(robot: str, kind: str) -> str:
    """Robot id of the plant a policy kind is evaluated on."""
    return keys.validate_robot(f"{robot}-{kind}")


# ---------------------------------------------------------------------------------------------- demonstrations


def course_demos(data: Path, robot: str, course: str) -> list[demos.Demo]:
    """Complete demonstrations of ``course`` by ``robot`` that reached the goal, oldest first."""
    for _ in range(50):
        try:
            found = demos.list_demos(data, robot)
            break
        except FileNotFoundError:  # the logger renamed a file between the listing and the read
            time.sleep(0.1)
    else:
        raise RuntimeError(f"the demonstrations under {data} keep changing while being read")
    return [d for d in found if d.outcome == "goal" and d.metadata.get("course") == course and len(d.C) >= 2]


def ensure_demos(session, options: ExperimentOptions) -> list[demos.Demo]:
    """The first ``options.demos`` successful demonstrations of the course, recording the missing ones."""
    from services.commands.record import locate_files, record

    found = course_demos(options.data, options.robot, options.course)
    missing = options.demos - len(found)
    if missing > 0:
        progress(f"{len(found)} demonstration(s) of {options.course!r} found in {options.data}; recording {missing}")
        since, results = time.time(), []
        for i in range(missing):
            # one at a time with a pause: the teleop's answer to an episode's final pose must reach the plant
            # before the next reset, or the plant takes it as the next episode's first step
            results += record(session, options.robot, options.course, [options.seed + len(found) + i], 300.0)
            time.sleep(SETTLE)
        locate_files(session, options.robot, results, since)  # until the logger has closed every file
        found = course_demos(options.data, options.robot, options.course)
    else:
        progress(f"using {options.demos} recorded demonstration(s) of {options.course!r} from {options.data}")
    if not found:
        raise RuntimeError("no successful demonstration to train on")
    return found[: options.demos]


# ---------------------------------------------------------------------------------------------- training


def training_request(demo_ids: list[str], overrides: dict | None = None) -> dict:
    """The body of the experiment's training job: the demonstrations and only the hyper-parameters (or
    ``preset``) the user chose; the trainer's preset gives every other one (shared/training.py)."""
    return {"demos": list(demo_ids), **(overrides or {})}


def train(base_url: str, demo_ids: list[str], timeout: float, overrides: dict | None = None) -> str:
    """POST ``training_request(demo_ids, overrides)`` to the trainer and poll the job; returns the model id
    (RuntimeError if it is refused, fails or times out)."""
    from services.clients.trainer import TrainerClient

    with TrainerClient(base_url) as trainer:
        trainer.wait_healthy()
        return trainer.train(training_request(demo_ids, overrides), timeout=timeout)


def wait_for_policy_model(session, robot: str, model_id: str, timeout: float = 60.0) -> None:
    from services.zenoh_util import query_json

    deadline = time.monotonic() + timeout
    while True:
        replies = query_json(session, keys.stats_key(robot, "policy"))
        if any(reply.get("model_id") == model_id for reply in replies):
            return
        if time.monotonic() > deadline:
            raise RuntimeError(f"the policy did not load model {model_id} within {timeout:.0f} s: {replies}")
        time.sleep(0.2)


# ---------------------------------------------------------------------------------------------- trials


def run_trial(session, robot: str, kind: str, course: str, start, seed: int, timeout: float) -> offline.Trial:
    """Reset ``robot``'s plant at ``start`` and follow the episode on the bus until its outcome."""
    import zenoh

    bus = session.declare_subscriber(f"{keys.ROOT}/{robot}/**", zenoh.handlers.FifoChannel(65536))
    try:
        request = messages.encode(messages.ResetRequest(course=course, start=tuple(start), seed=seed))
        replies = list(session.get(keys.reset_key(robot), payload=request, timeout=10.0))
        if not replies or replies[0].ok is None:
            reason = replies[0].err.payload.to_bytes().decode(errors="replace") if replies else "no plant answered"
            raise RuntimeError(f"reset of {robot} failed: {reason}")
        first = messages.decode(replies[0].ok.payload.to_bytes(), messages.ResetReply).pose
        poses: dict[int, messages.Pose] = {first.seq: first}
        beliefs: dict[int, messages.Belief] = {}
        commands: dict[int, messages.ModeCommand] = {}
        deadline = time.monotonic() + timeout
        outcome, quiet_since = None, 0.0
        # after the outcome, wait until the policy has sent no command for SETTLE seconds: it may still answer
        # the final pose (it cannot know it was final), and that command must reach the plant before the next
        # reset, which would otherwise take it as its first step
        while outcome is None or time.monotonic() - quiet_since < SETTLE:
            sample = bus.try_recv()
            if sample is None:
                if time.monotonic() > deadline:
                    raise RuntimeError(f"trial of {kind} on {robot} did not end within {timeout:.0f} s")
                time.sleep(0.002)
                continue
            key, payload = str(sample.key_expr), sample.payload.to_bytes()
            if outcome is not None:
                if key == keys.cmd_key(robot):
                    quiet_since = time.monotonic()
                continue
            if key == keys.pose_key(robot):
                pose = messages.decode(payload, messages.Pose)
                if pose.seq >= first.seq:
                    poses.setdefault(pose.seq, pose)
            elif key == keys.belief_key(robot):
                belief = messages.decode(payload, messages.Belief)
                beliefs[belief.seq] = belief
            elif key == keys.cmd_key(robot):
                command = messages.decode(payload, messages.ModeCommand)
                commands[command.seq] = command
            elif key == keys.events_key(robot):
                event = messages.decode(payload, messages.Event)
                if event.kind in messages.TERMINAL_EVENT_KINDS and event.detail.get("seed") == seed:
                    outcome, quiet_since = event, time.monotonic()
    finally:
        bus.undeclare()
    ordered = [poses[s] for s in sorted(poses)]
    decisions = [
        PolicyDecision(commands[s].mode, dict(b.mode_probabilities), max(b.mode_probabilities.values()),
                       b.mean, b.spread)
        for s, b in sorted(beliefs.items()) if s in commands
    ]
    return offline.Trial(
        policy=kind, start=tuple(float(v) for v in start), outcome=outcome.kind,
        distance=float(outcome.detail.get("distance", 0.0)), steps=int(outcome.detail.get("steps", 0)),
        true_poses=None, poses=np.array([(p.x, p.y, p.theta) for p in ordered]),
        heights=[p.height for p in ordered], modes=[d.mode for d in decisions], decisions=decisions,
    )


# ---------------------------------------------------------------------------------------------- the whole job


def _start_services(options: ExperimentOptions, endpoint: str, trainer_port: int, stack):
    from services.launcher import Supervisor

    policy_map = ",".join(f"{imitator(options.robot, kind)}={kind}" for kind in options.policies)
    env = {"MIMIC_COURSE": options.course, "MIMIC_PORT": str(trainer_port), "MIMIC_POLICY": "off",
           "MIMIC_POLICY_MAP": policy_map, "MIMIC_BAYES_CONFIG": json.dumps(options.bayes_config)}
    main = stack.enter_context(Supervisor(endpoint, options.robot, options.data, extra_env=env, echo=options.verbose))
    main.start(["router"])
    main.wait_alive(timeout=60.0)
    main.start(["plant", "logger", "teleop", "trainer", "policy"])
    plants = []
    for kind in options.policies:
        group = stack.enter_context(Supervisor(endpoint, imitator(options.robot, kind), options.data, extra_env=env,
                                               echo=options.verbose))
        group.start(["plant"])
        plants.append(group)
    for group in (main, *plants):
        group.wait_alive(timeout=120.0)


def run_experiment(options: ExperimentOptions) -> dict:
    """Run the whole experiment; returns the JSON-ready result (Table 1, demos, model id, figures, trials)."""
    import contextlib

    import zenoh

    from services.trainer.store import demo_id
    from services.zenoh_util import client_config

    clock = time.monotonic()
    unknown = sorted(set(options.policies) - set(POLICY_KINDS))
    if unknown or not options.policies:
        raise ValueError(f"policies must be some of {POLICY_KINDS}, got {list(options.policies)}")
    if options.runs < 1 or options.demos < 1:
        raise ValueError(f"--runs and --demos must be at least 1, got {options.runs} and {options.demos}")
    course = Course.load(options.course)
    config = BayesConfig.from_dict(options.bayes_config)
    endpoint, trainer_port = f"tcp/127.0.0.1:{_free_port()}", _free_port()
    with contextlib.ExitStack() as stack:
        progress(f"starting the services on {endpoint} (trainer on port {trainer_port})")
        _start_services(options, endpoint, trainer_port, stack)
        session = stack.enter_context(zenoh.open(client_config([endpoint], wait_seconds=30.0)))
        progress(f"services up after {time.monotonic() - clock:.0f} s")

        used = ensure_demos(session, options)
        ids = [demo_id(d.path) for d in used]
        progress(f"training on {len(ids)} demonstration(s) through the trainer's REST API")
        model_id = train(f"http://127.0.0.1:{trainer_port}", ids, options.training_timeout, options.training)
        wait_for_policy_model(session, options.robot, model_id)
        progress(f"model {model_id} trained and loaded by the policy ({time.monotonic() - clock:.0f} s)")

        demo_starts = [tuple(float(v) for v in d.Z[0]) for d in used]
        starts = offline.trial_starts(course, options.runs, options.seed, avoid=demo_starts)
        seeds = offline.trial_seeds(options.seed, options.runs)
        trials: dict[str, list[offline.Trial]] = {}
        for kind in options.policies:
            trials[kind] = []
            for i, (start, seed) in enumerate(zip(starts, seeds)):
                trial = run_trial(session, imitator(options.robot, kind), kind, options.course, start, seed,
                                  options.trial_timeout)
                trials[kind].append(trial)
                progress(f"{kind} trial {i + 1}/{options.runs}: {trial.outcome} after {trial.steps} steps, "
                         f"{trial.distance:.2f} m")
        model_blob = _model_blob(f"http://127.0.0.1:{trainer_port}", model_id)

    out = Path(options.out)
    figure_paths = [figures.trajectories(course, trials, out / "trajectories.png")]
    replay_identical = None
    if "bayes" in trials:
        path, replay_identical = _replay_figure(course, model_blob, trials["bayes"][0], seeds[0], out, config)
        figure_paths.append(path)
    result = {
        "course": options.course,
        "table": {kind: offline.summarise_trials(runs) for kind, runs in trials.items()},
        "demos": [{"id": i, "path": str(d.path), "steps": len(d.C), "start": list(s)}
                  for i, d, s in zip(ids, used, demo_starts)],
        "model_id": model_id,
        "bayes_config": config.to_dict(),
        "training": training_request(ids, options.training),
        "figures": figure_paths,
        #: whether the in-process replay drawn in Fig. 8 took exactly the bus trial's commands
        "replay_identical": replay_identical,
        "starts": [list(s) for s in starts],
        "trials": {kind: [t.to_dict() for t in runs] for kind, runs in trials.items()},
        "seconds": round(time.monotonic() - clock, 1),
    }
    out.mkdir(parents=True, exist_ok=True)
    (out / "result.json").write_text(json.dumps(result, indent=1))
    return result


def _model_blob(base_url: str, model_id: str) -> bytes:
    """The model's bundle, as the trainer serves it (``GET /v1/models/{id}/blob``)."""
    from services.clients.trainer import TrainerClient

    with TrainerClient(base_url) as trainer:
        return trainer.bundle(model_id)


def _replay_figure(course: Course, blob: bytes, trial: offline.Trial, seed: int, out: Path,
                   config: BayesConfig) -> tuple[str, bool]:
    """Fig. 8 from an in-process replay of a Bayesian trial (same bundle, start and seeds as on the bus); returns
    the figure's path and whether the replay took exactly the bus trial's commands."""
    from shared.bundle import ModelBundle

    policies = TrainedPolicies(ModelBundle.from_bytes(blob), config=config)
    replay = offline.run_trials(lambda: policies.make("bayes"), course, [trial.start], seeds=[seed])[0]
    same = replay.modes == trial.modes and replay.outcome == trial.outcome
    note = " (replay of bus trial 1: identical)" if same else f" (replay; bus trial 1: {trial.outcome}, {trial.steps} steps)"
    path = figures.belief_along_path(course, replay, out / "bayes_particles.png", note=note,
                                     help_threshold=config.help_threshold)
    return path, same

"""Learning from help calls over the real services: the operator takes over where the policy asks for help, the
takeovers are recorded and trained on, round after round (``mimic improve``).

    result = run_improve(ImproveOptions(course="long", demos=1, rounds=3, runs=10, seed=0))
    result["rounds"][-1]["autonomous_success"]        # trials that reached the goal with no takeover

It starts the router, plant, logger, teleop (the scripted expert), trainer and a Bayesian policy for robot
``hex1`` (children of this process on a free loopback port). Round 0 records ``demos`` expert demonstrations,
trains on them through the REST API and runs ``runs`` supervised trials: the policy drives, and where it calls
for help the plant hands the robot to the teleop, which drives on to the goal (shared/messages.py
``ResetRequest.supervised``). The logger records every trial as one file; the trainer lists a trial with a
takeover as an intervention and trains on the operator's segment of it. Each of the ``rounds`` later rounds
retrains on the demonstrations and every usable intervention recorded so far, waits until the policy runs the
new model (it follows the newest and swaps between episodes, never inside one), and runs ``runs`` new trials.

With ``compare`` the same rounds run a second time with the operator's effort spent on fresh demonstrations
from the start region instead (recorded on robot ``<robot>-fresh``, whose plant no policy drives): round k
records fresh demonstrations until they hold at least as many operator steps as the takeovers of round k − 1
taught, then trains on the initial and the fresh demonstrations only, and runs trials from the same starts.
"""

from __future__ import annotations

import contextlib
import json
import time
from dataclasses import dataclass
from pathlib import Path

import zenoh

from services.clients import bus
from services.clients.trainer import TrainerClient
from services.courses import load_course
from services.experiment import figures, offline
from services.experiment.runner import fresh_robot, progress, stack_robots
from services.launcher import Supervisor, free_port
from services.security.local import SECRETS_SUBDIR, LocalSecrets
from services.zenoh_util import client_config
from shared import demos
from shared.course import Course


@dataclass
class ImproveOptions:
    """What ``mimic improve`` runs (its command-line options) and the time limits it allows."""

    course: str = "default"
    demos: int = 1
    rounds: int = 3
    runs: int = 10
    seed: int = 0
    compare: bool = False
    out: Path = Path("out/improve")
    data: Path = Path("data/improve")
    robot: str = "hex1"
    verbose: bool = False
    trial_timeout: float = 120.0
    training_timeout: float = 600.0


def supervised_trial(session: zenoh.Session, robot: str, course: str, start, seed: int, timeout: float) -> dict:
    """One supervised episode: its outcome, whether and where the operator took over, who drove how many steps."""
    log = bus.run_episode(session, robot, course, start=start, seed=seed, timeout=timeout, supervised=True)
    takeover = log.takeover
    return {"episode": log.episode, "start": list(start), "outcome": log.outcome.kind,
            "takeover_seq": None if takeover is None else takeover.detail.get("pose_seq"),
            "policy_steps": log.steps_by("policy"), "operator_steps": log.steps_by("operator")}


def summarise_round(number: int, record: dict, trials: list[dict], taught: int) -> dict:
    """One row of the learning curve from the round's model record and trials. ``taught``: the operator steps the
    round's model learned from beyond the initial demonstrations."""
    return {
        "round": number,
        "model_id": record["id"],
        "parent": record["parent"],
        "recordings": len(record["demos"]),
        "interventions": len(record["interventions"]),
        "autonomous_success": sum(t["outcome"] == "goal" and t["takeover_seq"] is None for t in trials),
        "help": sum(t["takeover_seq"] is not None for t in trials),
        "collision": sum(t["outcome"] == "collision" for t in trials),
        "operator_steps": sum(t["operator_steps"] for t in trials),
        "trials": len(trials),
        "operator_steps_taught": taught,
    }


class _Rounds:
    """The shared parts of both arms: the session, the trainer, the trial starts of each round."""

    def __init__(self, session: zenoh.Session, trainer: TrainerClient, options: ImproveOptions, course: Course,
                 avoid: list):
        self.session, self.trainer, self.options = session, trainer, options
        self.starts = [offline.trial_starts(course, options.runs, options.seed + 1000 * (k + 1), avoid=avoid)
                       for k in range(options.rounds + 1)]
        self.seeds = [offline.trial_seeds(options.seed + 1000 * (k + 1), options.runs)
                      for k in range(options.rounds + 1)]
        #: the recordings of this run's trials: a data directory may hold an earlier run's, never learned from here
        self.recorded: set[str] = set()

    def train(self, demo_ids: list[str], parent: str | None) -> dict:
        """Train on ``demo_ids`` (REST), wait until the policy runs the new model; its record."""
        model_id = self.trainer.train({"demos": demo_ids, **({"parent": parent} if parent else {})},
                                      timeout=self.options.training_timeout, progress=progress)
        bus.wait_for_policy_model(self.session, self.options.robot, model_id, timeout=120.0)
        return self.trainer.model(model_id)

    def trials(self, number: int, arm: str) -> list[dict]:
        options, found = self.options, []
        for i, (start, seed) in enumerate(zip(self.starts[number], self.seeds[number])):
            trial = supervised_trial(self.session, options.robot, options.course, start, seed, options.trial_timeout)
            found.append(trial)
            took = "" if trial["takeover_seq"] is None else f", operator took over at pose {trial['takeover_seq']}"
            progress(f"{arm} round {number} trial {i + 1}/{options.runs}: {trial['outcome']}{took}")
        bus.locate_files(self.session, options.robot, found)  # every trial's file closed before the next training
        missing = [t["episode"] for t in found if not t["file"]]
        if missing:
            raise RuntimeError(f"the logger did not finish the files of episodes {missing}")
        self.recorded.update(t["id"] for t in found)
        return found


def describe_round(row: dict) -> str:
    """A round's row as one line of progress."""
    return (f"model {row['model_id']}: {row['autonomous_success']}/{row['trials']} autonomous successes, "
            f"{row['help']} help, {row['collision']} collision(s), {row['operator_steps']} operator steps "
            f"({row['operator_steps_taught']} taught)")


def _usable(trainer: TrainerClient, robot: str, course: str, kind: str) -> list[dict]:
    return [d for d in trainer.demos()
            if d["usable"] and d["robot"] == robot and d["course"] == course and d["kind"] == kind]


def _record(session: zenoh.Session, trainer: TrainerClient, robot: str, course: str, seeds: list[int]) -> list[dict]:
    """Record one expert demonstration per seed on ``robot``; the trainer's entries of the usable ones."""
    results = bus.record_demonstrations(session, robot, course, seeds, timeout=300.0, progress=None)
    bus.locate_files(session, robot, results)
    ids = {r["id"] for r in results if r.get("id")}
    return [d for d in _usable(trainer, robot, course, demos.DEMONSTRATION) if d["id"] in ids]


def _takeover_arm(rounds: _Rounds, initial: list[dict]) -> list[dict]:
    options, trainer = rounds.options, rounds.trainer
    rows, record, taught = [], None, 0
    for number in range(options.rounds + 1):
        if number == 0:
            record = rounds.train([d["id"] for d in initial], None)
        else:
            interventions = [d for d in _usable(trainer, options.robot, options.course, demos.INTERVENTION)
                             if d["id"] in rounds.recorded]
            taught = sum(d["operator_steps"] for d in interventions)
            record = rounds.train([d["id"] for d in initial + interventions], record["id"])
        rows.append(summarise_round(number, record, rounds.trials(number, "takeover"), taught))
        progress(f"takeover round {number}: {describe_round(rows[-1])}")
    return rows


def _fresh_arm(rounds: _Rounds, initial: list[dict], takeover_rows: list[dict]) -> list[dict]:
    """The comparison: each round buys fresh demonstrations with the operator steps the takeovers taught."""
    options, trainer = rounds.options, rounds.trainer
    fresh_robot = f"{options.robot}-fresh"
    rows, fresh, model_id = [takeover_rows[0] | {"arm": "fresh"}], [], takeover_rows[0]["model_id"]
    next_seed = options.seed + 500
    for number in range(1, options.rounds + 1):
        budget = takeover_rows[number]["operator_steps_taught"]
        while sum(d["steps"] for d in fresh) < budget:
            fresh += _record(rounds.session, trainer, fresh_robot, options.course, [next_seed])
            next_seed += 1
        record = rounds.train([d["id"] for d in initial + fresh], model_id)
        model_id, taught = record["id"], sum(d["steps"] for d in fresh)
        rows.append(summarise_round(number, record, rounds.trials(number, "fresh"), taught) | {"arm": "fresh"})
        progress(f"fresh round {number}: {describe_round(rows[-1])}")
    return rows


def run_improve(options: ImproveOptions) -> dict:
    """All rounds (and the comparison with ``compare``); returns the JSON-ready result, also in ``out``."""
    if options.demos < 1 or options.rounds < 0 or options.runs < 1:
        raise ValueError(f"--demos and --runs must be at least 1 and --rounds at least 0, got {options.demos}, "
                         f"{options.runs} and {options.rounds}")
    course = load_course(options.course)  # a bad course fails here, before any process starts
    clock = time.monotonic()
    endpoint, trainer_port = f"tcp/127.0.0.1:{free_port()}", free_port()
    env = {"MIMIC_COURSE": options.course, "MIMIC_PORT": str(trainer_port), "MIMIC_POLICY": "off",
           "MIMIC_POLICY_MAP": f"{options.robot}=bayes"}
    with contextlib.ExitStack() as stack:
        progress(f"starting the services on {endpoint} (trainer on port {trainer_port})")
        # `mimic view --data` can log in; the logins of every plant this stack runs
        secrets = LocalSecrets.load_or_create(options.data / SECRETS_SUBDIR, stack_robots(options.robot))
        main = stack.enter_context(Supervisor(endpoint, options.robot, options.data, extra_env=env,
                                              echo=options.verbose, restart=True, secrets=secrets))
        main.start(["router"])
        main.wait_alive(timeout=60.0)
        main.start(["plant", "logger", "teleop", "trainer", "policy"])
        if options.compare:
            fresh = stack.enter_context(Supervisor(endpoint, fresh_robot(options.robot), options.data, extra_env=env,
                                                   echo=options.verbose, restart=True, secrets=secrets))
            fresh.start(["plant", "logger", "teleop"])
            fresh.wait_alive(timeout=120.0)
        main.wait_alive(timeout=120.0)
        session = stack.enter_context(zenoh.open(client_config([endpoint], wait_seconds=30.0, auth=main.client_auth)))
        trainer = stack.enter_context(TrainerClient(f"http://127.0.0.1:{trainer_port}", token=main.trainer_token))
        trainer.wait_healthy()

        progress(f"recording {options.demos} initial demonstration(s) of {options.course!r}")
        initial = _record(session, trainer, options.robot, options.course,
                          [options.seed + i for i in range(options.demos)])
        if not initial:
            raise RuntimeError("no initial demonstration reached the goal")
        rounds = _Rounds(session, trainer, options, course, avoid=[d["start"] for d in initial])
        rows = _takeover_arm(rounds, initial)
        fresh_rows = _fresh_arm(rounds, initial, rows) if options.compare else None
        listing = [d for d in trainer.demos() if d["robot"] == options.robot and d["course"] == options.course]
    result = {
        "course": options.course,
        "rounds": rows,
        "fresh_demonstrations": fresh_rows,
        "initial_demos": [d["id"] for d in initial],
        "recordings": {kind: sum(d["kind"] == kind for d in listing)
                       for kind in (demos.DEMONSTRATION, demos.INTERVENTION, demos.TRIAL)},
        "unreadable_recordings": [d["id"] for d in listing if not d["complete"]],
        "seconds": round(time.monotonic() - clock, 1),
    }
    out = Path(options.out)
    out.mkdir(parents=True, exist_ok=True)
    result["figures"] = [figures.learning_curve(course.name, rows, fresh_rows, out / "learning_curve.png")]
    (out / "result.json").write_text(json.dumps(result, indent=1))
    return result

"""A fleet of robots driven by several policy workers at once, with one worker killed mid-run if asked.

    result = run_fleet(FleetOptions(robots=8, workers=2, runs=2, kill_worker_at=3.0))
    result["success"], result["decisions_per_s"], result["reassigned_after_kill_s"]

It starts a router, one plant process per robot (``hex1`` … ``hex<N>``) and ``workers`` policy processes in worker
mode (``worker-1`` …: each drives the robots rendezvous hashing gives it among the live workers, shared/fleet.py),
all secured with throw-away secrets. The model is fitted once, in this process, on expert demonstrations simulated
in-process (``offline.expert_demonstrations``, as ``mimic stress`` does), and this process stands in for the
trainer: it signs the bundle and serves it as the trainer role. Then every robot runs ``runs`` episodes at once
(one thread per robot, ``bus.run_episode``), from starts away from the demonstrations'.

With ``compare_workers`` the same episodes run first with one worker alone, then again once the others have
joined, so both decision rates come from one run on the same machine. ``kill_worker_at`` SIGKILLs the last worker
that many seconds into the (last) phase; ``reassigned_after_kill_s`` is the time from the kill until every robot
it drove got a command again, from a survivor (``reassigned_by_robot``: each robot's). Only an episode that was
running at the kill (reset before it) counts: one that starts after it is the survivor's from its reset, and the
time until it starts is the episode threads', not the failover's. ``busy_loops``
runs that many ``while True: pass`` processes beside the (last) phase, to measure the fleet on an oversubscribed
CPU (they die with this process, as every child does: services/launcher).

Latency is ``command.stamp − pose.stamp`` (both the wall clock of this host: the plant stamps the pose when the step
ends, the worker its command when it is decided), over every command; a decision is the first command answering a
pose, and a second one for the same pose is counted as a double answer (the plant ignores it and counts it too:
``ignored_not_current_pose``). The same command seen again is a resend after the plant's watchdog
(``sent_again``): when the first one was only late, not lost, the plant ignores whichever comes second, so
``ignored_not_current_pose`` can reach ``double_answers + sent_again`` and no more.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import zenoh

from services.clients import bus
from services.courses import load_course
from services.experiment import offline
from services.experiment.runner import progress, router_serving_bundle
from services.launcher import Supervisor, free_port, spawn
from shared.policy import POLICY_KINDS, BayesConfig
from services.security.local import LocalSecrets
from services.zenoh_util import query_json
from shared import fleet, keys, messages

#: the robot id the router's group announces itself under
ROUTER_GROUP = "fleet-router"


@dataclass
class FleetOptions:
    """What ``mimic fleet`` runs (its command-line options) and the time limits it allows."""

    robots: int = 8
    workers: int = 2
    runs: int = 2
    course: str = "default"
    demos: int = 10
    seed: int = 0
    policy: str = "bayes"
    #: seconds into the (last) phase at which the last worker is SIGKILLed; None: no kill
    kill_worker_at: float | None = None
    #: run the episodes with one worker first, then with all of them
    compare_workers: bool = False
    bayes_config: dict = field(default_factory=dict)
    #: CPU-bound processes run beside the (last) phase
    busy_loops: int = 0
    verbose: bool = False
    episode_timeout: float = 300.0


def robot_names(n: int) -> list[str]:
    return [keys.validate_robot(f"hex{i + 1}") for i in range(n)]


def worker_names(n: int) -> list[str]:
    return [keys.validate_id(f"worker-{i + 1}", "worker id") for i in range(n)]


@contextlib.contextmanager
def busy_loops(n: int):
    """``n`` processes spinning ``while True: pass`` while the block runs (an oversubscribed CPU), killed after."""
    loops = [spawn([sys.executable, "-c", "while True: pass"], stdin=subprocess.DEVNULL) for _ in range(n)]
    try:
        yield loops
    finally:
        for loop in loops:
            loop.kill()
        for loop in loops:
            loop.wait()


@dataclass
class Phase:
    """The episodes of one phase: each robot's logs, in order, and when the phase ran."""

    workers: list[str]
    logs: dict[str, list[bus.EpisodeLog]]
    seconds: float
    killed: str | None = None
    kill_stamp: float | None = None


def _check(options: FleetOptions) -> None:
    if min(options.robots, options.workers, options.runs, options.demos) < 1:
        raise ValueError("--robots, --workers, --runs and --demos must be at least 1")
    if options.busy_loops < 0:
        raise ValueError(f"--busy-loops must be at least 0, got {options.busy_loops}")
    if options.policy not in POLICY_KINDS:
        raise ValueError(f"policy must be one of {POLICY_KINDS}, got {options.policy!r}")
    if options.kill_worker_at is not None and options.workers < 2:
        raise ValueError("--kill-worker-at needs at least 2 workers (a survivor to take over)")


def _start_workers(stack: contextlib.ExitStack, endpoint: str, names: list[str], env: dict, secrets: LocalSecrets,
                   verbose: bool) -> dict[str, Supervisor]:
    groups = {}
    for name in names:
        group = stack.enter_context(Supervisor(endpoint, name, Path("."), extra_env={**env, "MIMIC_WORKER_ID": name},
                                               echo=verbose, secrets=secrets))
        group.start(["policy"])
        groups[name] = group
    for group in groups.values():
        group.wait_alive(timeout=120.0)
    return groups


def _wait_for_fleet(session: zenoh.Session, workers: list[str], model_id: str, timeout: float = 60.0) -> None:
    """Block until every worker runs ``model_id`` and sees exactly ``workers`` live."""
    for worker in workers:
        bus.wait_for_policy_model(session, worker, model_id, timeout=timeout)
    deadline = time.monotonic() + timeout
    while True:
        seen = {worker: [reply.get("workers") for reply in query_json(session, keys.stats_key(worker, "policy"))]
                for worker in workers}
        if all(views == [sorted(workers)] for views in seen.values()):
            return
        if time.monotonic() > deadline:
            raise RuntimeError(f"the workers do not agree on the live set {sorted(workers)}: {seen}")
        time.sleep(0.1)


def _run_phase(session: zenoh.Session, robots: list[str], workers: list[str], options: FleetOptions,
               starts: list, seeds: list[int], victim: Supervisor | None, victim_name: str | None) -> Phase:
    """Every robot's ``runs`` episodes at once (a thread each); the victim worker is killed on the way if given."""
    logs: dict[str, list[bus.EpisodeLog]] = {robot: [] for robot in robots}
    errors: list[Exception] = []

    def drive(index: int, robot: str) -> None:
        try:
            for run in range(options.runs):
                slot = index * options.runs + run
                logs[robot].append(bus.run_episode(session, robot, options.course, start=starts[slot],
                                                   seed=seeds[slot], timeout=options.episode_timeout,
                                                   with_beliefs=False))
        except Exception as error:  # reported once every thread has ended
            errors.append(error)

    threads = [threading.Thread(target=drive, args=(i, robot), daemon=True) for i, robot in enumerate(robots)]
    clock = time.monotonic()
    for thread in threads:
        thread.start()
    kill_stamp = None
    if victim is not None:
        end = clock + options.kill_worker_at
        while time.monotonic() < end and any(thread.is_alive() for thread in threads):
            time.sleep(0.01)
        if any(thread.is_alive() for thread in threads):
            os.kill(victim.children["policy"].pid, signal.SIGKILL)
            kill_stamp = time.time()
            progress(f"killed {victim_name} (SIGKILL) {time.monotonic() - clock:.1f} s into the run")
        else:
            progress(f"every episode ended before {options.kill_worker_at} s: no worker killed")
            victim_name = None
    for thread in threads:
        thread.join()
    seconds = time.monotonic() - clock
    if errors:
        raise RuntimeError(f"{len(errors)} robot(s) did not finish their episodes: {errors[0]}")
    return Phase(workers, logs, seconds, victim_name, kill_stamp)


def _summary(phase: Phase, robots: list[str]) -> dict:
    """Outcomes, latency, decision rate, double answers and the time to reassignment of one phase."""
    outcomes = {robot: [log.outcome.kind for log in logs] for robot, logs in phase.logs.items()}
    latencies, decisions, doubles, again = [], 0, 0, 0
    #: per robot, its first command after the kill in the episode that was running at the kill
    first_after_kill: dict[str, float] = {}
    for robot, logs in phase.logs.items():
        for log in logs:
            stamps = {}
            for pose in log.poses:
                stamps.setdefault(pose.seq, pose.stamp)
            answered: dict[int, tuple[int, float]] = {}
            for command in log.commands:
                decision = (command.seq, command.stamp)  # a command sent again after a watchdog is the same one
                if answered.get(command.pose_seq, decision) != decision:
                    doubles += 1
                elif command.pose_seq in answered:
                    again += 1
                    continue
                latencies.append(command.stamp - stamps.get(command.pose_seq, command.stamp))
                answered[command.pose_seq] = decision
                if phase.kill_stamp is not None and log.reset.pose.stamp < phase.kill_stamp < command.stamp:
                    first_after_kill[robot] = min(first_after_kill.get(robot, np.inf), command.stamp)
            decisions += len(answered)
    ended = [kind for kinds in outcomes.values() for kind in kinds]
    counts = {column: ended.count(outcome) for outcome, column in messages.OUTCOME_COLUMNS.items()}
    shares = fleet.shares(robots, phase.workers)
    reassigned, waits = None, {}
    if phase.killed is not None:
        # a robot with no episode running at the kill (or whose running one needed no command after it) had
        # nothing to be reassigned; None when no robot of the killed worker had
        waits = {robot: round(first_after_kill[robot] - phase.kill_stamp, 3) for robot in shares[phase.killed]
                 if robot in first_after_kill}
        reassigned = max(waits.values(), default=None)
    latency_ms = 1000 * np.asarray(latencies)
    return {
        "workers": len(phase.workers), "episodes": sum(map(len, outcomes.values())), **counts,
        "latency_ms": {"p50": round(float(np.percentile(latency_ms, 50)), 2),
                       "p99": round(float(np.percentile(latency_ms, 99)), 2)},
        "decisions": decisions, "seconds": round(phase.seconds, 2),
        "decisions_per_s": round(decisions / phase.seconds, 1), "double_answers": doubles,
        "sent_again": again,
        "reassigned_after_kill_s": reassigned, "reassigned_by_robot": waits, "killed": phase.killed,
        "shares": shares, "outcomes": outcomes,
    }


def run_fleet(options: FleetOptions) -> dict:
    """Start the fleet, run the episodes (each phase), and return the JSON-ready report (see the module docstring);
    its top-level figures are those of the last phase (every worker)."""
    _check(options)
    course = load_course(options.course)
    config = BayesConfig.from_dict(options.bayes_config)
    robots, workers = robot_names(options.robots), worker_names(options.workers)
    clock = time.monotonic()
    progress(f"fitting the model on {options.demos} expert demonstrations of {options.course!r}")
    shown = offline.expert_demonstrations(course, n=options.demos, seed=options.seed)
    if not shown.pairs:
        raise RuntimeError(f"no demonstration reached the goal on {options.course!r}")
    bundle = offline.train(shown.pairs, config=config, seed=options.seed).bundle.to_bytes()
    n = options.robots * options.runs
    starts = offline.trial_starts(course, n, options.seed, avoid=shown.starts)
    seeds = offline.trial_seeds(options.seed, n)
    model_id = f"fleet-{options.seed}"
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    phases: list[Phase] = []
    with contextlib.ExitStack() as stack:
        # one plant login per robot: each plant may publish under its own robot's keys only
        secrets, session = router_serving_bundle(stack, endpoint, ROUTER_GROUP, model_id, bundle, robots,
                                                 options.verbose)
        progress(f"starting {len(robots)} plants and {len(workers)} workers on {endpoint}")
        plants = [stack.enter_context(Supervisor(endpoint, robot, Path("."), extra_env={"MIMIC_COURSE": options.course},
                                                 echo=options.verbose, secrets=secrets)) for robot in robots]
        for plant in plants:
            plant.start(["plant"])
        for plant in plants:
            plant.wait_alive(timeout=120.0)
        env = {"MIMIC_POLICY": options.policy, "MIMIC_MODEL_ID": model_id,
               "MIMIC_BAYES_CONFIG": json.dumps(config.to_dict())}
        first = workers[:1] if options.compare_workers else workers
        groups = _start_workers(stack, endpoint, first, env, secrets, options.verbose)
        _wait_for_fleet(session, first, model_id)
        progress(f"fleet up after {time.monotonic() - clock:.0f} s")
        if options.compare_workers:
            phases.append(_run_phase(session, robots, first, options, starts, seeds, None, None))
            progress(f"1 worker: {_summary(phases[-1], robots)['decisions_per_s']} decisions/s")
            groups |= _start_workers(stack, endpoint, workers[1:], env, secrets, options.verbose)
            _wait_for_fleet(session, workers, model_id)
        victim_name = workers[-1] if options.kill_worker_at is not None else None
        with busy_loops(options.busy_loops):
            if options.busy_loops:
                progress(f"{options.busy_loops} busy loop(s) running beside the fleet")
            phases.append(_run_phase(session, robots, workers, options, starts, seeds,
                                     groups.get(victim_name), victim_name))
        plant_counters = {robot: reply.get("counters", {}) for robot in robots
                          for reply in query_json(session, keys.stats_key(robot, "plant"))}
        worker_stats = {worker: reply for worker in workers
                        for reply in query_json(session, keys.stats_key(worker, "policy"))}
    summaries = [_summary(phase, robots) for phase in phases]
    last = summaries[-1]
    result = {
        "robots": options.robots, "workers": options.workers,
        **{key: last[key] for key in ("episodes", "success", "collision", "help", "timeout", "latency_ms",
                                      "decisions_per_s", "reassigned_after_kill_s", "reassigned_by_robot",
                                      "double_answers")},
        "sent_again": sum(summary["sent_again"] for summary in summaries),
        "ignored_not_current_pose": sum(c.get("ignored_not_current_pose", 0) for c in plant_counters.values()),
        "course": options.course, "runs": options.runs, "policy": options.policy, "model_id": model_id,
        "per_robot": {robot: {"outcomes": last["outcomes"][robot],
                              "worker": fleet.owner(robot, workers)} for robot in robots},
        "per_worker": {worker: {"robots": last["shares"][worker],
                                "decisions_by_robot": worker_stats.get(worker, {}).get("served"),
                                "counters": worker_stats.get(worker, {}).get("counters"),
                                "inbox_dropped": worker_stats.get(worker, {}).get("inbox_dropped"),
                                "killed": worker == last["killed"]} for worker in workers},
        "busy_loops": options.busy_loops,
        "phases": [{key: value for key, value in summary.items() if key != "outcomes"} for summary in summaries],
        "seconds": round(time.monotonic() - clock, 1),
    }
    if options.compare_workers:
        result["speedup_vs_1_worker"] = round(last["decisions_per_s"] / summaries[0]["decisions_per_s"], 2)
    return result

"""``mimic fleet [--robots 8] [--workers 2] [--runs 2] [--course C] [--kill-worker-at S] [--compare-workers]
[--busy-loops N] [--json]``: a fleet of robots shared by policy workers (services/experiment/fleet.py).

Starts a router, one plant per robot and the policy workers, fits the model once and serves it as the trainer,
runs ``--runs`` episodes per robot at once and prints per robot the outcomes and per worker the robots it drove,
the pose→command latency p50/p99 and the decisions per second. ``--kill-worker-at S`` SIGKILLs one worker S seconds
into the run and reports how long its robots (those with an episode running at the kill) waited for a survivor;
``--compare-workers`` runs the same episodes with one worker first; ``--busy-loops N`` runs N CPU-bound processes
beside the (last) phase, to measure the fleet on an oversubscribed machine. ``--json`` prints one object as the
last line: ``{"robots", "workers", "episodes", "success", "collision", "help", "timeout", "latency_ms": {"p50",
"p99"}, "decisions_per_s", "reassigned_after_kill_s", "reassigned_by_robot", "double_answers", "sent_again",
"ignored_not_current_pose", "per_robot", "per_worker", "phases", ...}``.
"""

from __future__ import annotations

import argparse

from services.commands.experiment import KINDS, course_argument, positive


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--robots", type=positive, default=8, help="robots, one plant process each (default: 8)")
    parser.add_argument("--workers", type=positive, default=2, help="policy workers (default: 2)")
    parser.add_argument("--runs", type=positive, default=2, help="episodes per robot (default: 2)")
    parser.add_argument("--course", type=course_argument, default="default",
                        help="shipped course name or a course TOML path")
    parser.add_argument("--demos", type=positive, default=10, help="expert demonstrations the model is fitted on")
    parser.add_argument("--policy", choices=KINDS, default="bayes", help="policy kind (default: bayes)")
    parser.add_argument("--seed", type=int, default=0, help="master seed (default: %(default)s)")
    parser.add_argument("--kill-worker-at", type=float, default=None, metavar="S",
                        help="SIGKILL the last worker S seconds into the run")
    parser.add_argument("--compare-workers", action="store_true",
                        help="run the same episodes with 1 worker first, for the speed-up in the same run")
    parser.add_argument("--busy-loops", type=int, default=0, metavar="N",
                        help="run N `while True: pass` processes beside the (last) phase (default: 0)")
    parser.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    parser.add_argument("--verbose", action="store_true", help="echo the services' logs")


def report(result: dict) -> str:
    lines = [f"{result['episodes']} episodes on {result['robots']} robots, {result['workers']} workers: "
             f"{result['success']} success, {result['collision']} collision, {result['help']} help, "
             f"{result['timeout']} timeout"]
    lines += [f"  {robot} (worker {row['worker']}): {', '.join(row['outcomes'])}"
              for robot, row in result["per_robot"].items()]
    lines += [f"  {worker}{' (killed)' if row['killed'] else ''}: {', '.join(row['robots']) or '-'}"
              for worker, row in result["per_worker"].items()]
    for phase in result["phases"]:
        lines.append(f"{phase['workers']} worker(s): {phase['decisions_per_s']} decisions/s, latency p50 "
                     f"{phase['latency_ms']['p50']} ms, p99 {phase['latency_ms']['p99']} ms, "
                     f"{phase['double_answers']} double answers, {phase['sent_again']} sent again after a watchdog")
    if "speedup_vs_1_worker" in result:
        lines.append(f"speed-up over 1 worker: {result['speedup_vs_1_worker']}x")
    if result["reassigned_after_kill_s"] is not None:
        waits = ", ".join(f"{robot} {wait} s" for robot, wait in result["reassigned_by_robot"].items())
        lines.append(f"every robot of the killed worker driven again after {result['reassigned_after_kill_s']} s "
                     f"({waits})")
    lines.append(f"commands the plants ignored as not answering the current pose: {result['ignored_not_current_pose']}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    import json
    import sys

    from services.experiment.fleet import FleetOptions, run_fleet

    options = FleetOptions(robots=args.robots, workers=args.workers, runs=args.runs, course=args.course,
                           demos=args.demos, seed=args.seed, policy=args.policy, kill_worker_at=args.kill_worker_at,
                           compare_workers=args.compare_workers, busy_loops=args.busy_loops, verbose=args.verbose)
    try:
        result = run_fleet(options)
    except (RuntimeError, ValueError) as error:
        print(f"mimic fleet: {error}", file=sys.stderr)
        return 1
    print(report(result))
    if args.json:
        print(json.dumps(result))
    return 0

"""Decisions per second of a fleet with one policy worker and with several, in the same run.

    python -m bench.fleet [--robots 8] [--workers 2] [--runs 2] [--course default] [--repeats 1] [--json]

``mimic fleet --compare-workers`` without a kill (services/experiment/fleet.py): the robots' episodes run with one
worker, then the same episodes (same starts and seeds) once the other workers have joined. Printed: each phase's
decisions per second and pose→command latency p50/p99, the ratio of the last phase's rate to the first's (the
target is ≥ 1.6 with 2 workers), and the double answers. ``--repeats K`` runs the whole comparison K times, each on
a fresh fleet, and prints the median ratio besides each run's: on a shared 2-core machine one run's ratio moves by
±0.3. With --json the last line is ``{"baseline_decisions_per_s", "decisions_per_s", "speedup", "phases": [...],
...}`` of the last run, plus ``"speedups"`` (one per run) and ``"speedup_median"``.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from services.experiment.fleet import FleetOptions, run_fleet


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robots", type=int, default=8)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--runs", type=int, default=2)
    parser.add_argument("--course", default="default")
    parser.add_argument("--repeats", type=int, default=1, help="whole comparisons, each on a fresh fleet")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    speedups = []
    for repeat in range(args.repeats):
        result = run_fleet(FleetOptions(robots=args.robots, workers=args.workers, runs=args.runs, course=args.course,
                                        compare_workers=True))
        for phase in result["phases"]:
            print(f"run {repeat + 1}: {phase['workers']} worker(s): {phase['decisions_per_s']} decisions/s "
                  f"({phase['decisions']} in {phase['seconds']} s), latency p50 {phase['latency_ms']['p50']} ms, "
                  f"p99 {phase['latency_ms']['p99']} ms, {phase['success']}/{phase['episodes']} success, "
                  f"{phase['double_answers']} double answers")
        speedups.append(result["speedup_vs_1_worker"])
        print(f"run {repeat + 1}: speed-up with {args.workers} workers: {speedups[-1]}x (target >= 1.6 with 2)")
    median = float(np.median(speedups))
    print(f"median speed-up over {args.repeats} run(s): {median:.2f}x")
    first, last = result["phases"][0], result["phases"][-1]
    if args.json:
        print(json.dumps({"baseline_decisions_per_s": first["decisions_per_s"],
                          "decisions_per_s": last["decisions_per_s"], "speedup": result["speedup_vs_1_worker"],
                          "ignored_not_current_pose": result["ignored_not_current_pose"],
                          "phases": result["phases"], "speedups": speedups, "speedup_median": round(median, 2)}))


if __name__ == "__main__":
    main()

"""``mimic sim``: run the scripted expert on a course and report how the runs ended.

    mimic sim --course default --runs 10 --seed 0 --plot out/sim.png
    mimic sim --course my_course.toml --json    # one JSON object on stdout

Run i uses seeds spawned from ``--seed`` for the plant and the expert, so a command line always
reproduces the same runs.
"""

from __future__ import annotations

import argparse

from services.commands.experiment import course_argument


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--course", type=course_argument, default="default",
                        help="shipped course name or a course TOML file (default: %(default)s)")
    parser.add_argument("--runs", type=int, default=10, help="number of demonstrations to run (default 10)")
    parser.add_argument("--seed", type=int, default=0, help="master seed (default 0)")
    parser.add_argument("--max-steps", type=int, help="steps before a run times out (default: the plant's)")
    parser.add_argument("--plot", metavar="PNG", help="draw the course and the trajectories to this file")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of text")


def run(args: argparse.Namespace) -> int:
    import json
    import sys

    import numpy as np

    from services.courses import load_course
    from services.plant.sim import HexapodSim, rollout
    from shared.messages import OUTCOME_COLUMNS
    from shared.operator import ExpertOperator

    if args.runs < 1:
        print(f"mimic sim: --runs must be at least 1, got {args.runs}", file=sys.stderr)
        return 2
    try:
        course = load_course(args.course)
        sim = HexapodSim(course) if args.max_steps is None else HexapodSim(course, max_steps=args.max_steps)
    except ValueError as error:
        print(f"mimic sim: {error}", file=sys.stderr)
        return 2
    expert = ExpertOperator(course)
    runs = []
    for child in np.random.SeedSequence(args.seed).spawn(args.runs):
        sim_seed, expert_seed = (int(s.generate_state(1)[0]) for s in child.spawn(2))
        expert.reset(seed=expert_seed)
        runs.append(rollout(sim, expert.act, seed=sim_seed))

    summary = {"runs": len(runs)}
    summary.update({column: sum(r.outcome == outcome for r in runs) for outcome, column in OUTCOME_COLUMNS.items()})
    summary["mean_distance"] = float(np.mean([r.distance for r in runs]))

    if args.plot:
        _plot(course, runs, args.plot)
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"course {course.name!r}: {summary['runs']} runs")
        for key in OUTCOME_COLUMNS.values():
            print(f"  {key:<9} {summary[key]}")
        print(f"  mean distance {summary['mean_distance']:.2f} m")
        if args.plot:
            print(f"  figure written to {args.plot}")
    return 0


def _plot(course, runs, path: str) -> None:
    from pathlib import Path

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from services import plots

    fig, ax = plt.subplots(figsize=(8, 5.5), layout="constrained")
    plots.plot_course(ax, course)
    plots.plot_trajectories(ax, [r.true_poses for r in runs], [r.heights for r in runs], [r.outcome for r in runs])
    successes = sum(r.outcome == "goal" for r in runs)
    ax.set_title(f"expert demonstrations on {course.name!r}: {successes}/{len(runs)} reached the goal")
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=150)
    plt.close(fig)

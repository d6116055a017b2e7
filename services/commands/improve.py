"""``mimic improve [--course C] [--demos 1] [--rounds 3] [--runs 10] [--seed S] [--compare] [--json] [--out DIR]``:
learning from help calls (services/experiment/improve.py).

Round 0 trains on ``--demos`` expert demonstrations and runs ``--runs`` supervised trials, in which the operator
(the scripted expert) takes over wherever the policy calls for help; each of the ``--rounds`` later rounds
retrains on everything recorded so far, the policy swaps to the new model between episodes, and runs new trials.
``--compare`` runs the same rounds again with the operator's steps spent on fresh demonstrations instead.
``--json`` prints one object as the last line: ``{"course", "rounds": [{"round", "model_id",
"autonomous_success", "help", "collision", "operator_steps", "trials", ...}], "fresh_demonstrations", ...}``.
``--out`` (default ``out/improve``) gets ``learning_curve.png`` and ``result.json``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from services.commands.experiment import course_argument, positive


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--course", type=course_argument, default="default",
                        help="shipped course name or a course TOML file (default: %(default)s)")
    parser.add_argument("--demos", type=positive, default=1, help="initial expert demonstrations")
    parser.add_argument("--rounds", type=int, default=3, help="rounds after round 0 (default: %(default)s)")
    parser.add_argument("--runs", type=positive, default=10, help="supervised trials per round")
    parser.add_argument("--seed", type=int, default=0, help="master seed (default: %(default)s)")
    parser.add_argument("--compare", action="store_true",
                        help="also spend the operator's steps on fresh demonstrations, for comparison")
    parser.add_argument("--data", type=Path, default=Path("data/improve"), help="recordings and models")
    parser.add_argument("--out", type=Path, default=Path("out/improve"), help="learning_curve.png, result.json")
    parser.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    parser.add_argument("--verbose", action="store_true", help="echo the services' logs")


def table(rows: list[dict]) -> str:
    lines = ["| round | model | autonomous success | help | collision | operator steps | taught |",
             "|---|---|---|---|---|---|---|"]
    lines += [f"| {r['round']} | {r['model_id']} | {r['autonomous_success']}/{r['trials']} | {r['help']} | "
              f"{r['collision']} | {r['operator_steps']} | {r['operator_steps_taught']} |" for r in rows]
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    import json
    import sys

    from services.experiment.improve import ImproveOptions, run_improve

    options = ImproveOptions(course=args.course, demos=args.demos, rounds=args.rounds, runs=args.runs,
                             seed=args.seed, compare=args.compare, data=args.data, out=args.out,
                             verbose=args.verbose)
    try:
        result = run_improve(options)
    except (RuntimeError, ValueError) as error:
        print(f"mimic improve: {error}", file=sys.stderr)
        return 1
    print(table(result["rounds"]))
    if result["fresh_demonstrations"]:
        print("\nthe same operator steps spent on fresh demonstrations:")
        print(table(result["fresh_demonstrations"]))
    if args.json:
        print(json.dumps(result))
    return 0

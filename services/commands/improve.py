"""``mimic improve [--robot hexapod|gym:<env id>] [--expert module:function] [--course C] [--demos 1] [--rounds 3] [--runs 10] [--seed S] [--compare] [--json] [--out DIR]``:
learning from help calls (services/experiment/improve.py).

Round 0 trains on ``--demos`` expert demonstrations and runs ``--runs`` supervised trials, in which the operator
(the scripted expert) takes over wherever the policy calls for help; each of the ``--rounds`` later rounds
retrains on everything recorded so far, the policy swaps to the new model between episodes, and runs new trials.
``--compare`` runs the same rounds again with the operator's steps spent on fresh demonstrations instead.
``--json`` prints one object as the last line: ``{"course", "rounds": [{"round", "model_id",
"autonomous_success", "help", "collision", "operator_steps", "trials", ...}], "fresh_demonstrations", ...}``.
``--out`` (default ``out/improve``) gets ``learning_curve.png`` and ``result.json``.

``--robot gym:<env id>`` runs the rounds on a Gymnasium task in-process (services/experiment/gym_offline.py
``improve``: the same takeover at a call for help, by the env's expert; no ``--compare``), from 10
demonstrations by default; its rows count ``failure`` (by acting) where the hexapod's count ``collision``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from services.commands.experiment import add_robot_arguments, check_robot_arguments, course_argument, positive

#: initial demonstrations by default: the hexapod's one, a Gymnasium task's ten (issue #28's set-up)
DEFAULT_DEMOS = {"hexapod": 1, "gym": 10}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--course", type=course_argument, default="default",
                        help="shipped course name or a course TOML file (default: %(default)s)")
    add_robot_arguments(parser)
    parser.add_argument("--demos", type=positive,
                        help="initial expert demonstrations (default: 1 on the hexapod, 10 on a gym:<env id> robot)")
    parser.add_argument("--rounds", type=int, default=3, help="rounds after round 0 (default: %(default)s)")
    parser.add_argument("--runs", type=positive, default=10, help="supervised trials per round")
    parser.add_argument("--seed", type=int, default=0, help="master seed (default: %(default)s)")
    parser.add_argument("--compare", action="store_true",
                        help="also spend the operator's steps on fresh demonstrations, for comparison")
    parser.add_argument("--data", type=Path, default=Path("data/improve"), help="recordings and models")
    parser.add_argument("--out", type=Path, default=Path("out/improve"), help="learning_curve.png, result.json")
    parser.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    parser.add_argument("--verbose", action="store_true", help="echo the services' logs")


def table(rows: list[dict], gym: bool = False) -> str:
    """The learning curve as a markdown table: a Gymnasium robot's counts its failures by acting, the hexapod's
    its collisions, the models and the operator steps they were taught."""
    columns = (("demonstrations", "failure", "timeout") if gym else ("model", "collision", "taught"))
    lines = [f"| round | {columns[0]} | autonomous success | help | {columns[1]} | operator steps | {columns[2]} |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        first, last = (r["demonstrations"], r["timeout"]) if gym else (r["model_id"], r["operator_steps_taught"])
        lines.append(f"| {r['round']} | {first} | {r['autonomous_success']}/{r['trials']} | {r['help']} | "
                     f"{r[columns[1]]} | {r['operator_steps']} | {last} |")
    return "\n".join(lines)


def run_gym(args: argparse.Namespace) -> dict:
    """The rounds on a Gymnasium task in-process; the result, also in ``--out``."""
    import json
    import sys

    from services.experiment import figures, gym_offline
    from shared.robot import gym_env_id

    if args.compare or args.course != "default":
        raise ValueError("a gym:<env id> robot runs its env's one course, and has no --compare")
    task = gym_offline.GymTask(gym_env_id(args.robot), args.expert, args.success_return)
    demos = args.demos or DEFAULT_DEMOS["gym"]
    shown = gym_offline.demonstrations(task, demos, args.seed)
    if not shown.pairs:
        raise RuntimeError(f"no demonstration of {task.env_id} succeeded")
    rows = gym_offline.improve(task, shown.pairs, rounds=args.rounds, runs=args.runs, seed=args.seed,
                               progress=lambda line: print(f"mimic improve: {line}", file=sys.stderr, flush=True))
    result = {"course": task.env_id, "robot_spec": args.robot, "demos": demos, "seed": args.seed, "rounds": rows,
              "fresh_demonstrations": None}
    args.out.mkdir(parents=True, exist_ok=True)
    result["figures"] = [figures.learning_curve(task.env_id, rows, None, args.out / "learning_curve.png")]
    (args.out / "result.json").write_text(json.dumps(result, indent=1))
    return result


def run(args: argparse.Namespace) -> int:
    import json
    import sys

    mismatch = check_robot_arguments(args, "improve")
    if mismatch:
        print(mismatch, file=sys.stderr)
        return 2
    from shared.robot import gym_env_id

    if gym_env_id(args.robot) is not None:
        try:
            result = run_gym(args)
        except (RuntimeError, ValueError) as error:
            print(f"mimic improve: {error}", file=sys.stderr)
            return 1
        print(table(result["rounds"], gym=True))
        if args.json:
            print(json.dumps(result))
        return 0
    if args.robot != "hexapod":
        print(f"mimic improve: the rounds run on the hexapod or a gym:<env id> robot, not {args.robot}", file=sys.stderr)
        return 2

    from services.experiment.improve import ImproveOptions, run_improve

    options = ImproveOptions(course=args.course, demos=args.demos or DEFAULT_DEMOS["hexapod"], rounds=args.rounds, runs=args.runs,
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

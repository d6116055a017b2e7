"""``mimic stress [--robot hexapod|gym:<env id>] [--expert module:function] [--course C] [--conditions LIST] [--runs 10] [--demos 10] [--seed S] [--policies …]
[--bus-check NAME] [--json] [--out DIR]``: Table 1 under stress conditions (services/experiment/stress.py).

Each condition runs every policy on the same demonstrations and trial starts, in-process with the trial code the
services run; ``--bus-check`` (default ``dropout20``, ``none`` to skip) runs that condition again over the real
services (a plant per policy with the condition's settings, a policy process) and reports whether every trial
ended the same way. ``--json`` prints one object as the last line:
``{"course", "conditions": {NAME: {POLICY: {"success", "collision", "help", "timeout"}}}, ...}``, where the
``expert`` entry of each condition is the scripted expert on the same starts through the same plant faults. ``--out``
writes ``stress.png`` (outcomes per policy and condition), ``stress.md`` (the table) and ``result.json``.

``--robot gym:<env id>`` runs a Gymnasium task in-process (services/experiment/gym_offline.py ``stress``) under the
conditions that apply to it (``GYM_CONDITIONS``: nominal, demos3, noisy, dropout20, sloppy), its table
success / failure / help / timeout; there is no bus check for it.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from services.commands.experiment import (KINDS, add_robot_arguments, check_robot_arguments, course_argument,
                                          policy_list, positive)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from services.experiment.stress import CONDITIONS

    parser.add_argument("--course", type=course_argument, default="default",
                        help="shipped course name or a course TOML file (default: %(default)s)")
    add_robot_arguments(parser)
    parser.add_argument("--conditions",
                        help=f"comma-separated subset of {','.join(CONDITIONS)} (default: all; a gym:<env id> robot: "
                        "of nominal,demos3,noisy,dropout20,sloppy)")
    parser.add_argument("--runs", type=positive, default=10, help="trials per policy and condition")
    parser.add_argument("--demos", type=positive, default=10, help="expert demonstrations (demos3 uses 3)")
    parser.add_argument("--seed", type=int, default=0, help="master seed (default: %(default)s)")
    parser.add_argument("--policies", type=policy_list, default=KINDS, help=f"comma-separated (default: {','.join(KINDS)})")
    parser.add_argument("--bus-check", metavar="NAME",
                        help="condition run again over the services (default: dropout20 on the hexapod, none on a "
                        "gym:<env id> robot; 'none' skips it)")
    parser.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    parser.add_argument("--out", type=Path, default=None, help="directory for stress.png, stress.md, result.json")


def markdown_table(result: dict) -> str:
    """The stress table: success / collision (a Gymnasium robot's failure by acting) / help / timeout per condition
    and policy."""
    kinds = list(next(iter(result["conditions"].values())))
    from shared.robot import gym_env_id

    failed = "failure" if gym_env_id(result.get("robot_spec", "")) is not None else "collision"
    lines = ["| condition | " + " | ".join(kinds) + " |", "|---|" + "---|" * len(kinds)]
    for name, row in result["conditions"].items():
        cells = [f"{row[k]['success']}/{row[k][failed]}/{row[k]['help']}/{row[k]['timeout']}" for k in kinds]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + f"\n\nsuccess/{failed}/help/timeout of " + f"{result['runs']} trials\n"


def gym_stress(args: argparse.Namespace, progress) -> dict:
    """The stress table of a Gymnasium robot (in-process; no course but the env's, no bus check)."""
    from services.experiment import gym_offline
    from shared.robot import gym_env_id

    if args.course != "default" or args.bus_check not in (None, "none"):
        raise ValueError("a gym:<env id> robot runs its env's one course, in-process: no --course, no --bus-check")
    conditions = gym_offline.parse_conditions(args.conditions or ",".join(gym_offline.GYM_CONDITIONS))
    task = gym_offline.GymTask(gym_env_id(args.robot), args.expert, args.success_return)
    return gym_offline.stress(task, conditions, runs=args.runs, demos=args.demos, seed=args.seed,
                              kinds=args.policies, progress=progress)


def run(args: argparse.Namespace) -> int:
    import json
    import sys

    from services.courses import load_course
    from services.experiment import figures, stress
    from shared.robot import gym_env_id

    def progress(text: str) -> None:
        print(f"mimic stress: {text}", file=sys.stderr, flush=True)

    mismatch = check_robot_arguments(args, "stress")
    if mismatch:
        print(mismatch, file=sys.stderr)
        return 2
    try:
        if gym_env_id(args.robot) is not None:
            result, check = gym_stress(args, progress), None
        elif args.robot != "hexapod":
            raise ValueError(f"the stress conditions are the hexapod's and a Gymnasium robot's, not {args.robot}'s")
        else:
            course = load_course(args.course)
            conditions = stress.parse_conditions(args.conditions or ",".join(stress.CONDITIONS))
            check_name = args.bus_check or "dropout20"
            check = None if check_name == "none" else stress.parse_conditions(check_name)
            if check is not None and len(check) != 1:
                raise ValueError(f"--bus-check names one condition, got {args.bus_check!r}")
            result = stress.run_stress(course, conditions, runs=args.runs, demos=args.demos, seed=args.seed,
                                       policies=args.policies, progress=progress, course_source=args.course)
        if check is not None:
            result["bus_check"] = stress.bus_check(course, args.course, check[0], runs=args.runs, demos=args.demos,
                                                   seed=args.seed, policies=args.policies, progress=progress)
    except (RuntimeError, ValueError) as error:
        print(f"mimic stress: {error}", file=sys.stderr)
        return 1
    table = markdown_table(result)
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        result["figures"] = [figures.stress_outcomes(result, args.out / "stress.png")]
        (args.out / "stress.md").write_text(f"Stress conditions on {result['course']!r}\n\n{table}")
        (args.out / "result.json").write_text(json.dumps(result, indent=1))
    if args.json:
        print(json.dumps(result))
    else:
        print(table)
        if "bus_check" in result:
            check = result["bus_check"]
            print(f"over the services, {check['condition']}: every trial as in-process: {check['identical']}")
    return 0

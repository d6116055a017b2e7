"""``mimic experiment [--robot hexapod|pipe|gym:<env id>] [--expert module:function] [--course default] [--runs 10] [--demos 10] [--policies bayes,knn,gmm,bc] [--seed 0]
[--out out/experiment] [--data data] [--training JSON] [--json]``: the paper's Table 1 over the real services.

Starts router, plant, logger, teleop, trainer and policy as child processes on a free loopback port, records the
missing expert demonstrations, trains through the trainer's REST API, runs every policy from the same unseen
start poses and prints, per policy, the runs ending in success / collision / call for help / timeout and the mean
distance of successful and failed runs (``--json``: one object with ``table``, ``demos``, ``model_id``,
``figures``, ``starts``, ``trials``, the ``bayes_config`` used and ``training``, the request body it sent).
Figures and ``result.json`` go to ``--out``; progress to stderr. Exits 1 when a trial was not recorded (its
logger lost it), naming the trials (``missing_recordings``), as ``mimic evaluate`` does.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

#: ``shared.policy.POLICY_KINDS`` spelled out: importing it takes a second every command line would pay
KINDS = ("bayes", "knn", "gmm", "bc")


def policy_list(text: str, allowed: tuple[str, ...] = KINDS) -> tuple[str, ...]:
    kinds = tuple(dict.fromkeys(part.strip() for part in text.split(",") if part.strip()))
    if not kinds or any(kind not in allowed for kind in kinds):
        raise argparse.ArgumentTypeError(f"expected a comma-separated subset of {','.join(allowed)}, got {text!r}")
    return kinds


def json_object(text: str) -> dict:
    import json

    try:
        value = json.loads(text)
    except json.JSONDecodeError as error:
        raise argparse.ArgumentTypeError(f"expected a JSON object, got {text!r}: {error}") from None
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError(f"expected a JSON object, got {text!r}")
    return value


def course_argument(text: str) -> str:
    """``--course``: a shipped course's name, or a course TOML file, named by its absolute path
    (``services.courses.resolve_course``) so the services and the recordings name it the same from any directory."""
    from services.courses import resolve_course

    try:
        return resolve_course(text)
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


def training_request(text: str) -> dict:
    """``--training``: a JSON object of training request fields, checked against the trainer's request schema
    (``TrainingJobCreate``) before anything starts; the demonstrations are the command's to choose."""
    import json

    from pydantic import ValidationError

    from services.trainer.schemas import TrainingJobCreate

    value = json_object(text)
    chosen = sorted({"demos", "course", "robot_spec"} & set(value))
    if chosen:
        raise argparse.ArgumentTypeError(f"the command chooses the demonstrations (--demos, --course, --robot): leave "
                                         f"{', '.join(map(json.dumps, chosen))} out of --training")
    try:
        TrainingJobCreate.model_validate(value)
    except ValidationError as error:
        problems = "; ".join(f"{'.'.join(map(str, e['loc'])) or 'request'}: {e['msg']}" for e in error.errors())
        fields = [name for name in TrainingJobCreate.model_fields if name not in ("demos", "course", "robot_spec")]
        raise argparse.ArgumentTypeError(f"{problems} (fields: {', '.join(fields)})") from None
    return value


def robot_argument(text: str) -> str:
    """``--robot``: a shipped robot's name or ``gym:<env id>`` (``shared.robot.check_robot_name``)."""
    from shared.robot import check_robot_name

    try:
        return check_robot_name(text)
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


def add_robot_arguments(parser: argparse.ArgumentParser) -> None:
    """The options that say which robot a command runs (``mimic experiment``, ``stress``, ``improve``)."""
    parser.add_argument("--robot", type=robot_argument, default="hexapod",
                        help="the robot the plants simulate: hexapod (§5) on --course, pipe (§4) on its one course "
                        "with the demonstrator's rule as the expert, or gym:<env id>, a Gymnasium env with Discrete "
                        "actions and a Box observation (mimic[gym]) on its one course, with --expert "
                        "(default: %(default)s)")
    parser.add_argument("--expert", metavar="MODULE:FUNCTION",
                        help="a Gymnasium robot's expert, module:function or path/to/file.py:function, called as "
                        "function(env.unwrapped, observation) -> action (default: the shipped one for the env)")
    parser.add_argument("--success-return", type=float, metavar="R",
                        help="a Gymnasium episode succeeds at this return (default: the env spec's reward_threshold)")


def check_robot_arguments(args: argparse.Namespace, command: str) -> str | None:
    """Why ``--expert``/``--success-return`` do not go with ``--robot`` (they are a Gymnasium robot's), or None."""
    from shared.robot import gym_env_id

    if gym_env_id(args.robot) is not None:
        return None
    given = [name for name, value in (("--expert", args.expert), ("--success-return", args.success_return))
             if value is not None]
    if not given:
        return None
    return f"mimic {command}: {' and '.join(given)} {'is' if len(given) == 1 else 'are'} for a gym:<env id> robot, not {args.robot}"


def positive(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text}")
    return value


def add_trial_arguments(parser: argparse.ArgumentParser, out: str, course_default: str | None = "default") -> None:
    """The options ``mimic experiment`` and ``mimic evaluate`` share: what to run and where results go
    (``course_default`` None: the course the model was trained on)."""
    parser.add_argument("--course", type=course_argument, default=course_default,
                        help="shipped course name or a course TOML file (default: "
                        f"{course_default or 'the course the model was trained on'})")
    parser.add_argument("--runs", type=positive, default=10, help="trials per policy (default: %(default)s)")
    parser.add_argument("--policies", type=policy_list, default=KINDS,
                        help="comma-separated: bayes (particle filter), knn, gmm, bc (behaviour cloning with memory) "
                        f"(default: {','.join(KINDS)})")
    parser.add_argument("--seed", type=int, default=0, help="master seed (default: %(default)s)")
    parser.add_argument("--out", type=Path, default=Path(out), help="figures and result.json (default: %(default)s)")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    parser.add_argument("--bayes-config", type=json_object, default={}, metavar="JSON",
                        help='BayesConfig overrides for the policy, e.g. \'{"filter": {"n_particles": 400}}\'')
    parser.add_argument("--verbose", action="store_true", help="copy the services' logs to stderr")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_trial_arguments(parser, "out/experiment")
    parser.add_argument("--demos", type=positive, default=10, help="expert demonstrations (default: %(default)s)")
    parser.add_argument("--data", type=Path, default=Path(os.environ.get("MIMIC_DATA_DIR", "data")),
                        help="demonstrations and models (default: %(default)s)")
    add_robot_arguments(parser)
    parser.add_argument("--training", type=training_request, default={}, metavar="JSON",
                        help="training request fields besides the demonstrations, e.g. '{\"preset\": \"paper\"}' or "
                        "'{\"bandwidth\": [0.03, 0.03, 0.08]}' (default: none, the trainer's default preset)")


#: Table 1's columns: the failure by acting, and the two measured ones with how their values print (the hexapod's
#: and the pipe's; a Gymnasium robot's)
_COLUMNS = {False: ("collision", (("dist. success", "distance_success"), ("dist. failure", "distance_failure")),
                    "{:.2f} m"),
            True: ("failure", (("return success", "return_success"), ("return other", "return_other")), "{:.1f}")}


def format_table(result: dict) -> str:
    """Table 1 as text (a Gymnasium robot's with its failures by acting and its returns)."""
    from shared.robot import gym_env_id

    gym = gym_env_id(result.get("robot_spec", "")) is not None
    failed, measured, number = _COLUMNS[gym]
    header = (f"{'policy':<8} {'success':>7} {failed:>9} {'help':>5} {'timeout':>7}"
              + "".join(f"  {title:>14}" for title, _ in measured))
    robot = result["robot_spec"] if gym else repr(result["course"])
    lines = [f"Table 1 on {robot}: model {result['model_id']} ({len(result['model_demos'])} demonstrations)",
             header, "-" * len(header)]
    for kind, row in result["table"].items():
        values = [number.format(row[key]) if row[key] is not None else "-" for _, key in measured]
        lines.append(f"{kind:<8} {row['success']:>7} {row[failed]:>9} {row['help']:>5} {row['timeout']:>7}"
                     + "".join(f"  {value:>14}" for value in values))
    lines.append(f"figures: {', '.join(result.get('figures', [])) or 'none'}  ({result['seconds']:.0f} s)")
    return "\n".join(lines)


def exit_code_for_recordings(result: dict, command: str) -> int:
    """1, after naming them on stderr, when a trial was not recorded (the results stand: result.json is written,
    listing each trial's recording); else 0. ``mimic experiment`` and ``mimic evaluate`` end this way."""
    import sys

    if not result["missing_recordings"]:
        return 0
    print(f"mimic {command}: not recorded: {', '.join(result['missing_recordings'])} (the logger lost them; "
          f"result.json lists each trial's recording)", file=sys.stderr)
    return 1


def run(args: argparse.Namespace) -> int:
    import json
    import sys

    from services.experiment.runner import ExperimentOptions, run_experiment

    mismatch = check_robot_arguments(args, "experiment")
    if mismatch:
        print(mismatch, file=sys.stderr)
        return 2
    options = ExperimentOptions(course=args.course, runs=args.runs, demos=args.demos, policies=args.policies,
                                seed=args.seed, out=args.out, data=args.data, verbose=args.verbose,
                                bayes_config=args.bayes_config, training=args.training, robot_spec=args.robot,
                                expert=args.expert, success_return=args.success_return)
    try:
        result = run_experiment(options)
    except (RuntimeError, ValueError) as error:
        print(f"mimic experiment: {error}", file=sys.stderr)
        return 1
    print(json.dumps(result) if args.json else format_table(result))
    return exit_code_for_recordings(result, "experiment")

"""``mimic evaluate --model ID [--course C] [--runs 10] [--policies bayes,knn,gmm,bc] [--seed 0] [--json]``: Table 1
of a model trained earlier (``POST /v1/training-jobs``), over the services already running.

Needs a router on ``--endpoint`` and the trainer at ``--trainer`` (``mimic up`` starts both); starts, for the
duration of the command, one plant per evaluated policy (robot ``<robot>-<policy>``) and a policy process pinned
to the model, which it receives over Zenoh. The trial starts avoid the starts of the model's demonstrations.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from services.commands.experiment import add_trial_arguments, exit_code_for_recordings, format_table
from shared.keys import validate_id


def _model_id(text: str) -> str:
    try:
        return validate_id(text, "model id")
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--model", type=_model_id, required=True, help="model id (GET /v1/models lists them)")
    add_trial_arguments(parser, "out/evaluate", course_default=None)
    parser.add_argument("--endpoint", default=os.environ.get("MIMIC_ZENOH_CONNECT", "tcp/127.0.0.1:7447"),
                        help="router endpoint (default: %(default)s)")
    parser.add_argument("--trainer", help="the trainer's base URL (default: that of the `mimic up` running on --data, "
                        "else http://127.0.0.1:$MIMIC_PORT, port 8000 without MIMIC_PORT)")
    parser.add_argument("--robot", default=os.environ.get("MIMIC_ROBOT", "hex1"),
                        help="robot id the evaluation plants are named after (default: %(default)s)")
    parser.add_argument("--data", type=Path, default=Path(os.environ.get("MIMIC_DATA_DIR", "data")),
                        help="the running services' data directory: trials are recorded there, and the bus credentials "
                             "are its secrets/ (`mimic up` makes them; default: %(default)s)")


def run(args: argparse.Namespace) -> int:
    import json
    import sys

    from services.experiment.runner import EvaluationOptions, run_evaluation
    from services.launcher.instance import running_trainer_url

    options = EvaluationOptions(model_id=args.model, course=args.course, runs=args.runs, policies=args.policies,
                                seed=args.seed, out=args.out, endpoint=args.endpoint,
                                trainer_url=args.trainer or running_trainer_url(args.data), robot=args.robot,
                                verbose=args.verbose, bayes_config=args.bayes_config,
                                data=args.data)
    try:
        result = run_evaluation(options)
    except (RuntimeError, ValueError) as error:
        print(f"mimic evaluate: {error}", file=sys.stderr)
        return 1
    print(json.dumps(result) if args.json else format_table(result))
    return exit_code_for_recordings(result, "evaluate")

"""``mimic up [--teleop] [--endpoint tcp/127.0.0.1:7447] [--robot hex1] [--data DIR] [--course NAME]
[--trainer-port 8000]``: run router + plant + logger + trainer (+ the expert teleop) until Ctrl-C or until one of
them dies. The bus is authenticated, access-controlled and models are signed with the secrets in
``<data>/secrets`` (made at the first start; ``mimic evaluate`` and ``mimic record`` use the same)."""

from __future__ import annotations

import argparse
import os
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--teleop", action="store_true", help="also start the scripted expert operator")
    parser.add_argument("--endpoint", default=os.environ.get("MIMIC_ZENOH_CONNECT", "tcp/127.0.0.1:7447"),
                        help="router endpoint the services listen on / connect to (default: %(default)s)")
    parser.add_argument("--robot", default=os.environ.get("MIMIC_ROBOT", "hex1"), help="robot id")
    parser.add_argument("--data", type=Path, default=Path(os.environ.get("MIMIC_DATA_DIR", "data")),
                        help="data directory for demonstrations and models (default: %(default)s)")
    parser.add_argument("--course", default="default", help="the plant's default course")
    parser.add_argument("--trainer-port", type=int, default=int(os.environ.get("MIMIC_PORT", "8000")),
                        help="the trainer's HTTP port on 127.0.0.1 (default: %(default)s)")
    parser.add_argument("--timeout", type=float, default=30.0, help="seconds to wait for every service to be alive")


def run(args: argparse.Namespace) -> int:
    from services.experiment.runner import stack_robots
    from services.launcher import run_stack
    from services.security.local import SECRETS_SUBDIR, LocalSecrets
    from services.zenoh_util import stop_on_signals

    names = ["router", "plant", "logger", "trainer"] + (["teleop"] if args.teleop else [])
    env = {"MIMIC_COURSE": args.course, "MIMIC_PORT": str(args.trainer_port)}
    # the plant and teleop logins of the robot and of the trial robots `mimic evaluate` starts beside it
    secrets = LocalSecrets.load_or_create(args.data / SECRETS_SUBDIR, stack_robots(args.robot))
    return run_stack(names, args.endpoint, args.robot, args.data, stop_on_signals(), extra_env=env,
                     timeout=args.timeout, secrets=secrets)

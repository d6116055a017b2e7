"""``mimic up [--teleop] [--endpoint tcp/127.0.0.1:7447] [--robot hex1] [--data DIR] [--course NAME]``:
run router + plant + logger (+ the expert teleop) until Ctrl-C or until one of them dies."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--teleop", action="store_true", help="also start the scripted expert operator")
    parser.add_argument("--endpoint", default=os.environ.get("MIMIC_ZENOH_CONNECT", "tcp/127.0.0.1:7447"),
                        help="router endpoint the services listen on / connect to (default: %(default)s)")
    parser.add_argument("--robot", default=os.environ.get("MIMIC_ROBOT", "hex1"), help="robot id")
    parser.add_argument("--data", type=Path, default=Path(os.environ.get("MIMIC_DATA_DIR", "data")),
                        help="data directory for demonstrations (default: %(default)s)")
    parser.add_argument("--course", default="default", help="the plant's default course")
    parser.add_argument("--timeout", type=float, default=30.0, help="seconds to wait for every service to be alive")


def run(args: argparse.Namespace) -> int:
    from services.launcher import Supervisor
    from services.zenoh_util import stop_on_signals

    names = ["router", "plant", "logger"] + (["teleop"] if args.teleop else [])
    stop = stop_on_signals()
    with Supervisor(args.endpoint, args.robot, args.data, extra_env={"MIMIC_COURSE": args.course}) as group:
        group.start(names)
        try:
            group.wait_alive(args.timeout)
        except RuntimeError as error:
            print(f"mimic up: {error}", file=sys.stderr)
            return 1
        print(f"mimic up: {', '.join(names)} alive on {args.endpoint} (Ctrl-C stops)", file=sys.stderr)
        return group.watch(stop)

"""``mimic up [--teleop] [--endpoint tcp/127.0.0.1:7447] [--robot hex1] [--data DIR] [--course NAME]
[--trainer-port 8000] [--foxglove-port 8765]``: run router + plant + logger + trainer + the Foxglove bridge (+ the
expert teleop) until Ctrl-C or until one of them keeps dying. The bridge (services/foxglove_bridge) serves the bus
to Foxglove on ws://127.0.0.1:8765 as the read-only ``view`` role, every robot of the bus's logins declared from
the start; ``--foxglove-port 0`` starts none. The bus is authenticated, access-controlled and models are signed with the secrets in
``<data>/secrets`` (made at the first start; ``mimic evaluate`` and ``mimic record`` use the same).

Before it starts anything it refuses (exit 1, saying why) a data folder another ``mimic up`` holds (its lock file,
services/launcher/instance.py, which also tells ``mimic evaluate`` where the trainer is) and a router or trainer
port something listens on already (naming the process when it can). "alive" is printed once every service's token
is on the bus and the trainer's ``/healthz`` answers."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from services.commands.experiment import course_argument
from services.foxglove import SERVER_PORT


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--teleop", action="store_true", help="also start the scripted expert operator")
    parser.add_argument("--endpoint", default=os.environ.get("MIMIC_ZENOH_CONNECT", "tcp/127.0.0.1:7447"),
                        help="router endpoint the services listen on / connect to (default: %(default)s)")
    parser.add_argument("--robot", default=os.environ.get("MIMIC_ROBOT", "hex1"), help="robot id")
    parser.add_argument("--data", type=Path, default=Path(os.environ.get("MIMIC_DATA_DIR", "data")),
                        help="data directory for demonstrations and models (default: %(default)s)")
    parser.add_argument("--course", type=course_argument, default="default",
                        help="the plant's default course: a shipped course's name or a course TOML file")
    parser.add_argument("--trainer-port", type=int,
                        help="the trainer's HTTP port on 127.0.0.1 (default: $MIMIC_PORT, else 8000)")
    parser.add_argument("--foxglove-port", type=int, default=SERVER_PORT,
                        help="port of the Foxglove WebSocket server on 127.0.0.1, 0: none (default: %(default)s)")
    parser.add_argument("--timeout", type=float, default=30.0, help="seconds to wait for every service to be alive")


def port_problems(endpoint: str, trainer_port: int, foxglove_port: int = 0) -> list[str]:
    """What keeps the router (``endpoint``), the trainer (``trainer_port``) or the Foxglove bridge
    (``foxglove_port``, 0: none) from listening, one line each."""
    from services.launcher.ports import endpoint_address, port_problem

    host, port = endpoint_address(endpoint)
    problems = []
    if (problem := port_problem(host, port)) is not None:
        problems.append(f"the router's port (--endpoint {endpoint}): {problem}")
    if (problem := port_problem("127.0.0.1", trainer_port)) is not None:
        problems.append(f"the trainer's port (--trainer-port {trainer_port}): {problem}")
    if foxglove_port and (problem := port_problem("127.0.0.1", foxglove_port)) is not None:
        problems.append(f"the Foxglove bridge's port (--foxglove-port {foxglove_port}): {problem}")
    return problems


def run(args: argparse.Namespace) -> int:
    from services.experiment.runner import stack_robots
    from services.launcher import run_stack
    from services.launcher.instance import DataFolderInUse, UpLock, default_trainer_port, trainer_url
    from services.security.local import SECRETS_SUBDIR, LocalSecrets
    from services.zenoh_util import parse_endpoints, stop_on_signals

    try:
        endpoints = parse_endpoints(args.endpoint)
    except ValueError as error:
        print(f"mimic up: --endpoint: {error}", file=sys.stderr)
        return 2
    if len(endpoints) != 1:
        print("mimic up: --endpoint takes one endpoint, e.g. tcp/127.0.0.1:7447", file=sys.stderr)
        return 2
    endpoint = endpoints[0]
    port = default_trainer_port() if args.trainer_port is None else args.trainer_port
    url = trainer_url(port)
    stop = stop_on_signals()
    try:
        with UpLock(args.data, {"endpoint": endpoint, "trainer_url": url, "robot": args.robot,
                                "foxglove_port": args.foxglove_port or None}):
            problems = port_problems(endpoint, port, args.foxglove_port)
            if problems:
                for problem in problems:
                    print(f"mimic up: {problem}", file=sys.stderr)
                print("mimic up: nothing started; stop what holds the port or choose another", file=sys.stderr)
                return 1
            names = (["router", "plant", "logger", "trainer"] + (["foxglove_bridge"] if args.foxglove_port else [])
                     + (["teleop"] if args.teleop else []))
            env = {"MIMIC_COURSE": args.course, "MIMIC_PORT": str(port)}
            # the plant and teleop logins of the robot and of the trial robots `mimic evaluate` starts beside it
            secrets = LocalSecrets.load_or_create(args.data / SECRETS_SUBDIR, stack_robots(args.robot))
            bridge = ["--port", str(args.foxglove_port), "--robots", ",".join(secrets.robots)]
            if args.foxglove_port:
                print(f"mimic up: Foxglove on ws://127.0.0.1:{args.foxglove_port} (Open connection in Foxglove)",
                      file=sys.stderr)
            return run_stack(names, endpoint, args.robot, args.data, stop, extra_env=env, timeout=args.timeout,
                             secrets=secrets, health_urls={"trainer": f"{url}/healthz"},
                             args={"foxglove_bridge": bridge})
    except DataFolderInUse as error:
        print(f"mimic up: {error}", file=sys.stderr)
        return 1

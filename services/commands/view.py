"""``mimic view [--port 8080] [--foxglove-port 8765] [--endpoint tcp/127.0.0.1:7447] [--course NAME]``: the live
view of the robots on a running bus (``mimic up``, ``mimic experiment``, ...) at http://127.0.0.1:PORT/ and, beside
it, the bus in Foxglove at ws://127.0.0.1:FOXGLOVE_PORT (services/foxglove_bridge; ``--foxglove-port 0``: none;
by default none when the ``mimic up`` running on ``--data`` serves Foxglove itself), until Ctrl-C or SIGTERM. The page is served at once; while no router answers, stderr and the page's status line say
so and the view keeps trying. On the bus of ``mimic up`` both log in as the read-only ``view`` role with the
secrets of ``--data`` (its data directory). A port something listens on already is refused before anything
starts (exit 1, naming the process when it can).

A robot without a map (the pipe robot, a Gymnasium env: its reset event's description has no step guard) is not
drawn on a course: its panel plots each state dimension, the belief's mode probabilities and the commanded mode over
the episode's steps, named as its description names them; the hexapod's course is drawn as before.

``mimic view --file X.mcap`` plays one recording instead, with no bus and no Foxglove server: the same drawing on a
timeline (play, pause, scrub) with plots of the mode probabilities and of the commanded against the executed mode
(a robot without a map: its panel, up to the frame shown); a file that is not a readable recording is refused (exit
1, saying why)."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from services.commands.experiment import course_argument
from services.foxglove import SERVER_PORT


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--port", type=int, default=8080, help="port of the page on 127.0.0.1 (default: %(default)s)")
    parser.add_argument("--foxglove-port", type=int,
                        help=f"port of the Foxglove WebSocket server on 127.0.0.1, 0: none (default: none when the "
                             f"`mimic up` on --data serves Foxglove itself, else {SERVER_PORT})")
    parser.add_argument("--file", type=Path, help="replay this recording (an episode's .mcap) instead of the bus")
    parser.add_argument("--endpoint", default=os.environ.get("MIMIC_ZENOH_CONNECT", "tcp/127.0.0.1:7447"),
                        help="router endpoint to connect to (default: %(default)s)")
    parser.add_argument("--course", type=course_argument, default=os.environ.get("MIMIC_COURSE", "default"),
                        help="shipped course or course TOML file drawn for a robot until a reset names its own "
                             "(default: %(default)s)")
    parser.add_argument("--data", type=Path, default=Path(os.environ.get("MIMIC_DATA_DIR", "data")),
                        help="the running services' data directory, whose secrets/ are the bus credentials (none "
                             "there: the environment's, e.g. an open bus; default: %(default)s)")


def run(args: argparse.Namespace) -> int:
    import functools
    import logging
    import sys
    import threading

    from services.foxglove_bridge.__main__ import bus_auth, bus_robots
    from services.foxglove_bridge.service import main as serve_foxglove
    from services.launcher.instance import running_up
    from services.launcher.ports import port_problem
    from services.view.replay import ReplayError, load_replay
    from services.view.service import course_named, main, replay_main
    from services.zenoh_util import client_config, parse_endpoints, stop_on_signals

    try:
        endpoints = parse_endpoints(args.endpoint)
    except ValueError as error:
        print(f"mimic view: --endpoint: {error}", file=sys.stderr)
        return 2
    replay = None
    if args.file is not None:
        try:
            replay = load_replay(args.file, functools.partial(course_named, args.course), args.course)
        except ReplayError as error:
            print(f"mimic view: --file: {error}", file=sys.stderr)
            return 1
    foxglove_port = args.foxglove_port
    if foxglove_port is None and replay is None:
        served = (running_up(args.data) or {}).get("foxglove_port")
        if served:
            print(f"mimic view: Foxglove is served by the `mimic up` on {args.data} at ws://127.0.0.1:{served}",
                  file=sys.stderr)
        foxglove_port = 0 if served else SERVER_PORT
    serves_foxglove = replay is None and foxglove_port
    ports = {"--port": args.port} | ({"--foxglove-port": foxglove_port} if serves_foxglove else {})
    problems = [f"mimic view: {flag} {port}: {problem}" for flag, port in ports.items()
                if (problem := port_problem("127.0.0.1", port)) is not None]
    if problems:
        print("\n".join(problems + ["mimic view: nothing started; stop what holds the port or choose another"]),
              file=sys.stderr)
        return 1
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    stop = stop_on_signals()
    if replay is not None:
        replay_main(replay, "127.0.0.1", args.port, args.course, stop, logging.getLogger("mimic.view"))
        return 0
    auth = bus_auth(args.data)
    if serves_foxglove:
        threading.Thread(target=serve_foxglove, name="foxglove-bridge", daemon=True,
                         args=(client_config(endpoints, auth=auth), "127.0.0.1", foxglove_port, stop,
                               logging.getLogger("mimic.foxglove_bridge"), bus_robots(args.data))).start()
    main(endpoints, auth, "127.0.0.1", args.port, args.course, stop, logging.getLogger("mimic.view"))
    return 0

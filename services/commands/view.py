"""``mimic view [--port 8080] [--endpoint tcp/127.0.0.1:7447] [--course NAME]``: the live view of the robots on
a running bus (``mimic up``, ``mimic experiment``, ...) at http://127.0.0.1:PORT/ until Ctrl-C or SIGTERM. The
page is served at once; while no router answers, stderr and the page's status line say so and the view keeps
trying. On the bus of ``mimic up`` it logs in as the read-only ``view`` role with the secrets of ``--data`` (its
data directory)."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from services.commands.experiment import course_argument


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--port", type=int, default=8080, help="port of the page on 127.0.0.1 (default: %(default)s)")
    parser.add_argument("--endpoint", default=os.environ.get("MIMIC_ZENOH_CONNECT", "tcp/127.0.0.1:7447"),
                        help="router endpoint to connect to (default: %(default)s)")
    parser.add_argument("--course", type=course_argument, default=os.environ.get("MIMIC_COURSE", "default"),
                        help="shipped course or course TOML file drawn for a robot until a reset names its own "
                             "(default: %(default)s)")
    parser.add_argument("--data", type=Path, default=Path(os.environ.get("MIMIC_DATA_DIR", "data")),
                        help="the running services' data directory, whose secrets/ are the bus credentials (none "
                             "there: the environment's, e.g. an open bus; default: %(default)s)")


def run(args: argparse.Namespace) -> int:
    import logging

    from services.security.local import SECRETS_SUBDIR, LocalSecrets
    from services.view.service import main
    from services.zenoh_util import parse_endpoints, stop_on_signals

    logging.basicConfig(level=logging.INFO, format="%(asctime)s view %(levelname)s %(message)s")
    secrets = LocalSecrets.load_if_made(args.data / SECRETS_SUBDIR)
    auth = None if secrets is None else secrets.auth("view")
    main(parse_endpoints(args.endpoint), auth, "127.0.0.1", args.port, args.course, stop_on_signals(),
         logging.getLogger("mimic.view"))
    return 0

"""``python -m services.router [--zenoh-listen tcp/127.0.0.1:7447]``: run the embedded Zenoh router until
SIGINT/SIGTERM. No zenohd binary is needed; scouting is off, so only explicit clients join."""

from __future__ import annotations

import logging
import sys
import threading

import zenoh

from services.settings import ServiceSettings
from services.zenoh_util import router_config, stop_on_signals
from shared import keys


def main(conf: zenoh.Config, stop: threading.Event, alive_key: str, log: logging.Logger) -> None:
    """Route until ``stop`` is set; ``alive_key`` is declared as liveliness token so launchers see the router."""
    with zenoh.open(conf) as session:
        token = session.liveliness().declare_token(alive_key)
        log.info("router %s up", session.zid())
        stop.wait()
        token.undeclare()
    log.info("router stopped")


if __name__ == "__main__":
    settings = ServiceSettings.from_cli(sys.argv[1:])
    log = settings.configure_logging("router")
    stop = stop_on_signals()
    main(router_config(settings.listen_endpoints), stop, keys.alive_key(settings.robot, "router"), log)

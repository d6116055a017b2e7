"""``python -m services.router [--zenoh-listen tcp/127.0.0.1:7447] [--zenoh-router-connect tcp/hostA:7447]``: run
the embedded Zenoh router until SIGINT/SIGTERM. No zenohd binary is needed; scouting is off, so only explicit
clients join, and only the routers named in ``--zenoh-router-connect`` are linked to (README "Two hosts")."""

from __future__ import annotations

import logging
import sys
import threading

import zenoh

from pydantic import Field, field_validator

from services.settings import ServiceSettings
from services.zenoh_util import parse_endpoints, router_config, stop_on_signals
from shared import keys


def main(conf: zenoh.Config, stop: threading.Event, alive_key: str, log: logging.Logger) -> None:
    """Route until ``stop`` is set; ``alive_key`` is declared as liveliness token so launchers see the router."""
    with zenoh.open(conf) as session:
        token = session.liveliness().declare_token(alive_key)
        log.info("router %s up", session.zid())
        stop.wait()
        token.undeclare()
    log.info("router stopped")


class RouterSettings(ServiceSettings):
    """The embedded Zenoh router of one mimic bus (scouting off: only explicit clients and routers join)."""

    zenoh_router_connect: str = Field("", description="comma-separated listen endpoints of other routers to link "
                                      "to (default: none, a bus of one router)")

    @field_validator("zenoh_router_connect")
    @classmethod
    def _routers(cls, value: str) -> str:
        parse_endpoints(value)
        return value


if __name__ == "__main__":
    settings = RouterSettings.from_cli(sys.argv[1:])
    log = settings.configure_logging("router")
    stop = stop_on_signals()
    conf = router_config(settings.listen_endpoints, connect=parse_endpoints(settings.zenoh_router_connect))
    main(conf, stop, keys.alive_key(settings.robot, "router"), log)

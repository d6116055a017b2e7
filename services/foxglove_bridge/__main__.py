"""``python -m services.foxglove_bridge [--host 127.0.0.1] [--port 8765] [--robots hex1,hex2]``: the bus live in
Foxglove. On a bus with secrets (``mimic up``: ``<data>/secrets``) it logs in as the read-only ``view`` role and
declares from the start the channels of every robot with a plant login there."""

from __future__ import annotations

import os
import sys
from pathlib import Path

from pydantic import Field

from services.foxglove import SERVER_PORT
from services.foxglove_bridge.service import main
from services.security.auth import CREDENTIALS_ENV, BusAuth
from services.security.local import SECRETS_SUBDIR, LocalSecrets
from services.settings import ServiceSettings
from services.zenoh_util import client_config, stop_on_signals


class BridgeSettings(ServiceSettings):
    """The bus live in Foxglove: a Foxglove WebSocket server (foxglove-sdk) carrying every robot's channels."""

    host: str = Field("127.0.0.1", description="address the WebSocket server listens on (loopback unless told)")
    port: int = Field(SERVER_PORT, ge=0, le=65535, description="port of the WebSocket server")
    robots: str = Field("", description="comma-separated robots whose channels exist from the start (default: the "
                                        "robots with plant logins in <data-dir>/secrets, else --robot)")


def bus_auth(data_dir: Path) -> BusAuth | None:
    """The ``view`` role's identity when ``data_dir`` holds the bus's secrets; None: the environment's."""
    secrets = LocalSecrets.load_if_made(data_dir / SECRETS_SUBDIR)
    return None if secrets is None else secrets.auth("view")


def bus_robots(data_dir: Path) -> list[str]:
    """The robots the bus of ``data_dir``'s secrets has plant logins for (none: no secrets there)."""
    secrets = LocalSecrets.load_if_made(data_dir / SECRETS_SUBDIR)
    return [] if secrets is None else secrets.robots


if __name__ == "__main__":
    settings = BridgeSettings.from_cli(sys.argv[1:])
    log = settings.configure_logging("foxglove_bridge")
    robots = [robot for robot in settings.robots.split(",") if robot] or bus_robots(settings.data_dir) or [settings.robot]
    # a supervisor (mimic up) hands the view role's credentials in the environment; else those of --data-dir
    auth = None if os.environ.get(CREDENTIALS_ENV) else bus_auth(settings.data_dir)
    main(client_config(settings.connect_endpoints, auth=auth), settings.host, settings.port, stop_on_signals(), log,
         robots=robots, liveliness_robot=settings.robot)

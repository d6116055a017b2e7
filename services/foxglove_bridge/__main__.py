"""``python -m services.foxglove_bridge [--host 127.0.0.1] [--port 8765]``: the bus live in Foxglove. On a bus
with secrets (``mimic up``: ``<data>/secrets``) it logs in as the read-only ``view`` role."""

from __future__ import annotations

import sys
from pathlib import Path

from pydantic import Field

from services.foxglove_bridge.service import DEFAULT_PORT, main
from services.security.auth import BusAuth
from services.security.local import SECRETS_SUBDIR, LocalSecrets
from services.settings import ServiceSettings
from services.zenoh_util import client_config, stop_on_signals


class BridgeSettings(ServiceSettings):
    host: str = Field("127.0.0.1", description="address the WebSocket server listens on (loopback unless told)")
    port: int = Field(DEFAULT_PORT, ge=0, le=65535, description="port of the WebSocket server")


def bus_auth(data_dir: Path) -> BusAuth | None:
    """The ``view`` role's identity when ``data_dir`` holds the bus's secrets; None: the environment's."""
    secrets = LocalSecrets.load_if_made(data_dir / SECRETS_SUBDIR)
    return None if secrets is None else secrets.auth("view")


if __name__ == "__main__":
    settings = BridgeSettings.from_cli(sys.argv[1:])
    log = settings.configure_logging("foxglove_bridge")
    main(client_config(settings.connect_endpoints, auth=bus_auth(settings.data_dir)), settings.host, settings.port,
         stop_on_signals(), log)

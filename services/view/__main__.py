"""``python -m services.view [--port 8080] [--host 127.0.0.1] [--course default]``: serve the live view."""

from __future__ import annotations

import sys

from pydantic import Field

from services.settings import ServiceSettings
from services.view.service import main
from services.zenoh_util import stop_on_signals


class ViewSettings(ServiceSettings):
    """The live view: a web page of every robot on the bus."""

    host: str = Field("127.0.0.1", description="address the page is served on (loopback unless told otherwise)")
    port: int = Field(8080, ge=1, le=65535, description="port the page is served on")
    course: str = Field("default", description="shipped course drawn for a robot until a reset names its own")


if __name__ == "__main__":
    settings = ViewSettings.from_cli(sys.argv[1:])
    log = settings.configure_logging("view")
    main(settings.connect_endpoints, None, settings.host, settings.port, settings.course, stop_on_signals(), log)

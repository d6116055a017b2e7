"""``python -m services.logger [--robot hex1] [--data-dir data] [--chunk-size 4096]``: run the demo logger."""

from __future__ import annotations

import sys

from pydantic import Field

from services.logger.service import main
from services.settings import ServiceSettings
from services.zenoh_util import client_config, stop_on_signals


class LoggerSettings(ServiceSettings):
    """The demonstration logger: records each episode of the robot to an MCAP file under <data-dir>/demos."""

    chunk_size: int = Field(4096, gt=0, description="MCAP chunk size in bytes (a crash loses at most one chunk)")
    flush_seconds: float = Field(1.0, gt=0, description="close the open chunk at least this often")
    linger_seconds: float = Field(0.5, ge=0, description="keep a file open this long after its outcome for stragglers")


if __name__ == "__main__":
    settings = LoggerSettings.from_cli(sys.argv[1:])
    log = settings.configure_logging("logger")
    main(
        client_config(settings.connect_endpoints),
        settings.robot,
        settings.data_dir,
        stop_on_signals(),
        log,
        chunk_size=settings.chunk_size,
        flush_seconds=settings.flush_seconds,
        linger_seconds=settings.linger_seconds,
    )

"""``python -m services.trainer [--port 8000] [--data-dir data] [--model-dir DIR] [--zenoh-connect ""]``."""

from __future__ import annotations

import sys

import uvicorn

from services.trainer.app import create_app
from services.trainer.settings import TrainerSettings


def main(argv: list[str]) -> None:
    settings = TrainerSettings.from_cli(argv)
    settings.configure_logging("trainer")
    uvicorn.run(create_app(settings), host=settings.host, port=settings.port, log_level=settings.log_level.lower())


if __name__ == "__main__":  # the guard matters: spawned workers import this module as __mp_main__
    main(sys.argv[1:])

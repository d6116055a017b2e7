"""``python -m services.teleop [--robot hex1] [--expert module:function]``: the scripted expert demonstrates on every
reset (``--expert``: a Gymnasium robot's);
``--keyboard`` lets a person drive from this terminal instead."""

from __future__ import annotations

import sys

from pydantic import Field

from services.settings import ServiceSettings
from services.zenoh_util import client_config, stop_on_signals


class TeleopSettings(ServiceSettings):
    """The expert operator: the scripted expert demonstrates on every reset, or a person drives with --keyboard."""

    keyboard: bool = Field(False, description="drive from the terminal instead of the scripted expert")
    course: str = Field("default", description="course of the keyboard's reset key (r); the expert also accepts it")
    expert: str | None = Field(None, description="a Gymnasium robot's expert, module:function or "
                               "path/to/file.py:function, called function(env.unwrapped, observation) -> action "
                               "(default: the shipped one for the env)")


if __name__ == "__main__":
    settings = TeleopSettings.from_cli(sys.argv[1:])
    conf = client_config(settings.connect_endpoints)
    if settings.keyboard:
        from services.teleop import keyboard

        keyboard.main(conf, settings.robot, settings.course, stop_on_signals())
    else:
        from services.teleop.service import main

        main(conf, settings.robot, stop_on_signals(), settings.configure_logging("teleop"), settings.course,
             settings.expert)

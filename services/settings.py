"""Settings every mimic process shares, read from ``MIMIC_*`` environment variables and the command line.

    class PlantSettings(ServiceSettings): rate_hz: float = 20.0
    settings = PlantSettings.from_cli(sys.argv[1:])   # --rate-hz 5, or MIMIC_RATE_HZ=5

Command-line flags override the environment, which overrides the defaults. ``--help`` names the command as it is
run (``python -m services.plant``), each flag's plain type and its default once.
"""

from __future__ import annotations

import argparse
import inspect
import logging
import sys
import types
import typing
from pathlib import Path

from pydantic import Field, field_validator
from pydantic.fields import FieldInfo
from pydantic_settings import BaseSettings, CliSettingsSource, SettingsConfigDict

from services.zenoh_util import parse_endpoints
from shared.keys import validate_robot

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"


class ServiceSettings(BaseSettings):
    """Connection, identity and storage settings of any mimic process."""

    model_config = SettingsConfigDict(env_prefix="MIMIC_", cli_kebab_case=True, cli_implicit_flags=True)

    zenoh_connect: str = Field(DEFAULT_ENDPOINT, description="comma-separated router endpoints to connect to")
    zenoh_listen: str = Field(DEFAULT_ENDPOINT, description="comma-separated endpoints the router listens on")
    robot: str = Field("hex1", description="robot id served by this process")
    data_dir: Path = Field(Path("data"), description="directory for demonstrations and models")
    log_level: str = Field("INFO", description="Python logging level")

    @field_validator("zenoh_connect", "zenoh_listen")
    @classmethod
    def _endpoints(cls, value: str) -> str:
        parse_endpoints(value)
        return value

    @field_validator("robot")
    @classmethod
    def _robot(cls, value: str) -> str:
        return validate_robot(value)

    @property
    def connect_endpoints(self) -> list[str]:
        return parse_endpoints(self.zenoh_connect)

    @property
    def listen_endpoints(self) -> list[str]:
        return parse_endpoints(self.zenoh_listen)

    @classmethod
    def from_cli(cls, argv: list[str], prog: str | None = None):
        """Settings from ``argv`` flags on top of the environment; ``prog`` names the command in ``--help``
        (default: ``python -m <the package run>``)."""
        return cls(_cli_settings_source=cli_source(cls, prog or _prog())(args=argv))

    def configure_logging(self, service: str) -> logging.Logger:
        logging.basicConfig(level=self.log_level.upper(), format=f"%(asctime)s {service} %(levelname)s %(message)s")
        return logging.getLogger(f"mimic.{service}")


def cli_source(cls: type[ServiceSettings], prog: str) -> CliSettingsSource:
    """pydantic-settings' command line for ``cls``, with help in plain words: the class docstring as description,
    each flag's type without ``null``, its default once (a description that names its own default, as in
    ``(default: the newest one)``, keeps that one) and the environment variable every flag also is."""
    prefix = cls.model_config.get("env_prefix", "")
    parser = argparse.ArgumentParser(
        prog=prog, description=inspect.cleandoc(cls.__doc__ or "").replace("``", ""),
        allow_abbrev=False, formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=f"Every flag is also an environment variable: --data-dir DIR is {prefix.upper()}DATA_DIR=DIR.")

    def add_argument(group, *names: str, **kwargs):
        field = cls.model_fields.get(kwargs.get("dest", ""))
        if field is not None:
            kwargs["help"] = _help(field)
            if "metavar" in kwargs:
                kwargs["metavar"] = _metavar(field.annotation)
        return group.add_argument(*names, **kwargs)

    return CliSettingsSource(cls, cli_prog_name=prog, root_parser=parser, add_argument_method=add_argument)


def _prog() -> str:
    """How this process was started: ``python -m services.plant`` for a package's ``__main__``."""
    spec = getattr(sys.modules.get("__main__"), "__spec__", None)
    if spec is not None and spec.name:
        return f"python -m {spec.name.removesuffix('.__main__')}"
    return Path(sys.argv[0]).name


def _help(field: FieldInfo) -> str:
    description = (field.description or "").replace("%", "%%")
    if "(default" in description:
        return description
    if field.default_factory is not None:
        default = field.default_factory()
    else:
        default = field.default
    return f"{description} (default: {_shown(default)})".lstrip()


def _shown(value) -> str:
    """A default as it is typed on the command line."""
    if value is None or value == "":
        return "none"
    if isinstance(value, bool):
        return "on" if value else "off"
    if isinstance(value, (tuple, list)):
        return ",".join(map(str, value))
    if isinstance(value, dict):
        return "{}" if not value else str(value)
    return str(value)


_METAVARS = {str: "TEXT", int: "INT", float: "FLOAT", Path: "PATH", dict: "JSON"}


def _metavar(annotation) -> str:
    """A flag's value as a word: ``Path | None`` -> PATH, ``tuple[float, float, float]`` -> FLOAT,FLOAT,FLOAT."""
    args = [a for a in typing.get_args(annotation) if a is not type(None)]
    origin = typing.get_origin(annotation)
    if origin in (typing.Union, types.UnionType) and len(args) == 1:
        return _metavar(args[0])
    if origin is tuple:
        return ",".join(_metavar(a) for a in args)
    if origin is dict:
        return "JSON"
    return _METAVARS.get(annotation, getattr(annotation, "__name__", str(annotation)).upper())

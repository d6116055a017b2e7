"""Settings every mimic process shares, read from ``MIMIC_*`` environment variables and the command line.

    class PlantSettings(ServiceSettings): rate_hz: float = 20.0
    settings = PlantSettings.from_cli(sys.argv[1:])   # --rate-hz 5, or MIMIC_RATE_HZ=5

Command-line flags override the environment, which overrides the defaults.
"""

from __future__ import annotations

import logging
from pathlib import Path

from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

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
    def from_cli(cls, argv: list[str]):
        """Settings from ``argv`` flags on top of the environment."""
        return cls(_cli_parse_args=argv)

    def configure_logging(self, service: str) -> logging.Logger:
        logging.basicConfig(level=self.log_level.upper(), format=f"%(asctime)s {service} %(levelname)s %(message)s")
        return logging.getLogger(f"mimic.{service}")

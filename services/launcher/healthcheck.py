"""``python -m services.launcher.healthcheck SERVICE``: exit 0 when SERVICE's liveliness token for the robot in
``MIMIC_ROBOT`` is visible through the router in ``MIMIC_ZENOH_CONNECT``, 1 otherwise (the compose
healthcheck of the Zenoh services; the trainer's is its ``/healthz``)."""

from __future__ import annotations

import sys

import zenoh

from services.launcher import alive_services
from services.settings import ServiceSettings
from services.zenoh_util import client_config


def probe(settings: ServiceSettings, service: str, timeout: float = 3.0) -> bool:
    """Whether ``service`` is alive for ``settings.robot``; False when no router answers within ``timeout``."""
    try:
        with zenoh.open(client_config(settings.connect_endpoints, wait_seconds=timeout)) as session:
            return service in alive_services(session, settings.robot)
    except zenoh.ZError:
        return False


if __name__ == "__main__":
    if len(sys.argv) != 2:
        print("usage: python -m services.launcher.healthcheck SERVICE (router, plant, logger, teleop, policy, "
              "foxglove_bridge)",
              file=sys.stderr)
        sys.exit(2)
    sys.exit(0 if probe(ServiceSettings(), sys.argv[1]) else 1)

"""docker-compose.yml read the way compose would: each service's environment (env file, then its own) with its
``/run/secrets/<name>`` paths pointed at the files ``mimic secrets`` made (tests run the services without Docker)."""

from __future__ import annotations

from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[2]
COMPOSE = yaml.safe_load((ROOT / "docker-compose.yml").read_text())
#: the Dask cluster of the sweep profile (Dask's own commands, no mimic entry point or settings)
SWEEP_SERVICES = {name: service for name, service in COMPOSE["services"].items()
                  if "sweep" in service.get("profiles", [])}
#: the mimic services
SERVICES = {name: service for name, service in COMPOSE["services"].items() if name not in SWEEP_SERVICES}
#: what `docker compose up` starts: the services of no profile (the two-hosts profile's need `--profile two-hosts`)
DEFAULT_SERVICES = {name: service for name, service in SERVICES.items() if not service.get("profiles")}
SECRETS = COMPOSE["secrets"]


def compose_env(service: dict) -> dict[str, str]:
    """The variables compose sets in ``service``'s container."""
    env: dict[str, str] = {}
    files = service.get("env_file", [])
    for name in [files] if isinstance(files, str) else files:
        for line in (ROOT / name).read_text().splitlines():
            if line.strip() and not line.lstrip().startswith("#"):
                key, _, value = line.partition("=")
                env[key.strip()] = value.strip()
    env.update({key: str(value) for key, value in (service.get("environment") or {}).items()})
    return env


def secret_file(name: str, made: Path) -> Path:
    """Where compose's secret ``name`` comes from, with deploy/secrets/ replaced by ``made``."""
    source = SECRETS[name]["file"]
    return made / source.removeprefix("./deploy/secrets/") if source.startswith("./deploy/secrets/") \
        else ROOT / source


def with_secrets(env: dict[str, str], service: dict, made: Path) -> dict[str, str]:
    """``env`` with every /run/secrets/<name> path pointing at the made file; the service must mount it."""
    mounted = set(service.get("secrets", []))
    out = {}
    for key, value in env.items():
        if value.startswith("/run/secrets/"):
            name = value.removeprefix("/run/secrets/")
            assert name in mounted, f"{key} names secret {name}, which the service does not mount"
            value = str(secret_file(name, made))
        out[key] = value
    return out

"""docker-compose.yml against the package: every command is a real entry point, every variable it sets is read by
that service's settings class, every volume lands on a directory the service uses, and clients reach the router."""

from __future__ import annotations

import importlib
import importlib.util
import inspect
import os
from pathlib import Path, PurePosixPath

import pytest
import yaml

from services.recordings import DEMOS_SUBDIR
from services.settings import ServiceSettings

ROOT = Path(__file__).resolve().parents[2]
COMPOSE = yaml.safe_load((ROOT / "docker-compose.yml").read_text())
SERVICES = COMPOSE["services"]
ROUTER = "tcp/router:7447"


def _env(service: dict) -> dict[str, str]:
    env: dict[str, str] = {}
    files = service.get("env_file", [])
    for name in [files] if isinstance(files, str) else files:
        for line in (ROOT / name).read_text().splitlines():
            if line.strip() and not line.lstrip().startswith("#"):
                key, _, value = line.partition("=")
                env[key.strip()] = value.strip()
    env.update({key: str(value) for key, value in (service.get("environment") or {}).items()})
    return env


def _module(service: dict) -> str:
    command = service["command"]
    assert command[:2] == ["python", "-m"], f"command {command} is not 'python -m <module>'"
    return command[2]


def _settings_class(module_name: str) -> type[ServiceSettings]:
    """The most derived ServiceSettings class the entry point's ``__main__`` uses."""
    module = importlib.import_module(f"{module_name}.__main__")
    found = [obj for obj in vars(module).values()
             if inspect.isclass(obj) and issubclass(obj, ServiceSettings)]
    assert found, f"{module_name}.__main__ uses no ServiceSettings class"
    return max(found, key=lambda cls: len(cls.__mro__))


def _env_names(cls: type[ServiceSettings]) -> set[str]:
    prefix = cls.model_config.get("env_prefix", "")
    return {f"{prefix}{name}".upper() for name in cls.model_fields}


@pytest.mark.parametrize("name", sorted(SERVICES))
def test_service_runs_a_package_entry_point(name):
    module = _module(SERVICES[name])
    assert importlib.util.find_spec(module) is not None, f"{name}: no module {module}"
    assert importlib.util.find_spec(f"{module}.__main__") is not None, f"{name}: {module} has no __main__"


@pytest.mark.parametrize("name", sorted(SERVICES))
def test_every_variable_is_read_by_the_service_settings(name, monkeypatch):
    service = SERVICES[name]
    cls = _settings_class(_module(service))
    env = _env(service)
    unknown = sorted(set(env) - _env_names(cls))
    assert not unknown, f"{name}: {cls.__name__} does not read {unknown}"
    for key in [k for k in os.environ if k.startswith("MIMIC_")]:
        monkeypatch.delenv(key)
    for key, value in env.items():
        monkeypatch.setenv(key, value)
    settings = cls()  # every value parses and validates
    if name == "router":
        assert settings.listen_endpoints == ["tcp/0.0.0.0:7447"]
    else:
        assert settings.connect_endpoints == [ROUTER], f"{name} does not connect to the router service"
        assert "router" in service["depends_on"]


@pytest.mark.parametrize("name", sorted(SERVICES))
def test_volumes_are_the_service_data_and_model_dirs(name, monkeypatch):
    service = SERVICES[name]
    cls = _settings_class(_module(service))
    for key in [k for k in os.environ if k.startswith("MIMIC_")]:
        monkeypatch.delenv(key)
    for key, value in _env(service).items():
        monkeypatch.setenv(key, value)
    settings = cls()
    used = {PurePosixPath(settings.data_dir) / DEMOS_SUBDIR}
    if hasattr(settings, "model_store_dir"):
        used.add(PurePosixPath(settings.model_store_dir))
    for volume in service.get("volumes", []):
        source, target = volume.split(":")[:2]
        assert source in COMPOSE["volumes"], f"{name}: volume {source} is not declared"
        assert PurePosixPath(target) in used, f"{name}: {target} is none of its directories {sorted(map(str, used))}"


def test_the_deployment_shape():
    assert {"router", "plant", "logger", "teleop", "trainer", "policy"} <= set(SERVICES)
    assert SERVICES["trainer"]["ports"] == ["8000:8000"]
    assert all("healthcheck" in service for service in SERVICES.values())
    assert "/healthz" in " ".join(SERVICES["trainer"]["healthcheck"]["test"])
    assert {tuple(_module(s).split(".")[:2]) for s in SERVICES.values()} <= {
        ("services", name) for name in ("router", "plant", "logger", "teleop", "trainer", "policy")}
    writers = {name for name, s in SERVICES.items() for v in s.get("volumes", []) if not v.endswith(":ro")}
    assert writers == {"logger", "trainer"}  # demos are written by the logger only, models by the trainer only
    assert "volumes" not in SERVICES["policy"]  # the policy needs nothing but the bus
    # every healthcheck probe is a real module too
    for service in SERVICES.values():
        test = service["healthcheck"]["test"]
        if test[1:3] == ["python", "-m"]:
            assert importlib.util.find_spec(test[3]) is not None

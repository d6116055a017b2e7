"""docker-compose.yml against the package: every command is a real entry point, every variable it sets is read by
that service's settings class, every volume lands on a directory the service uses, and clients reach the router."""

from __future__ import annotations

import importlib
import importlib.util
import inspect
import os
import re
from pathlib import Path, PurePosixPath

import pytest

from services.experiment import sweep
from services.recordings import DEMOS_SUBDIR
from services.security.auth import ENV_NAMES as IDENTITY_ENV_NAMES
from services.security.local import LocalSecrets
from services.settings import ServiceSettings
from tests.integration._compose import COMPOSE, SECRETS, SERVICES, compose_env, secret_file, with_secrets

ROUTER = "tls/router:7447"
#: the Zenoh routers: the robot side's ``router`` and, in the two-hosts profile, the controller side's
ROUTERS = {name for name, service in SERVICES.items() if service["command"][2:] == ["services.router"]}


@pytest.fixture(scope="module")
def made(tmp_path_factory) -> Path:
    """What `mimic secrets --out deploy/secrets --tls` makes, in a temporary directory."""
    return LocalSecrets.create(tmp_path_factory.mktemp("deploy") / "secrets", tls=True).directory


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
    return {f"{prefix}{name}".upper() for name in cls.model_fields} | set(IDENTITY_ENV_NAMES)


@pytest.mark.parametrize("name", sorted(SERVICES))
def test_service_runs_a_package_entry_point(name):
    module = _module(SERVICES[name])
    assert importlib.util.find_spec(module) is not None, f"{name}: no module {module}"
    assert importlib.util.find_spec(f"{module}.__main__") is not None, f"{name}: {module} has no __main__"


@pytest.mark.parametrize("name", sorted(SERVICES))
def test_every_variable_is_read_by_the_service_settings(name, monkeypatch, made):
    service = SERVICES[name]
    cls = _settings_class(_module(service))
    env = with_secrets(compose_env(service), service, made)
    unknown = sorted(set(env) - _env_names(cls))
    assert not unknown, f"{name}: {cls.__name__} does not read {unknown}"
    for key in [k for k in os.environ if k.startswith("MIMIC_")]:
        monkeypatch.delenv(key)
    for key, value in env.items():
        monkeypatch.setenv(key, value)
    settings = cls()  # every value parses and validates
    if name in ROUTERS:
        assert settings.listen_endpoints == ["tls/0.0.0.0:7447"]
        if name != "router":  # another router links to the robot side's
            assert settings.zenoh_router_connect == ROUTER and "router" in service["depends_on"]
    else:  # a client of its side's router, which it waits for
        side = service["depends_on"][0]
        assert side in ROUTERS and settings.connect_endpoints == [f"tls/{side}:7447"], \
            f"{name} does not connect to the router it depends on"


@pytest.mark.parametrize("name", sorted(SERVICES))
def test_volumes_are_the_service_data_and_model_dirs(name, monkeypatch, made):
    service = SERVICES[name]
    cls = _settings_class(_module(service))
    for key in [k for k in os.environ if k.startswith("MIMIC_")]:
        monkeypatch.delenv(key)
    for key, value in with_secrets(compose_env(service), service, made).items():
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
    assert SERVICES["trainer"]["ports"] == ["127.0.0.1:8000:8000"]
    assert all("healthcheck" in service for service in SERVICES.values())
    assert "/healthz" in " ".join(SERVICES["trainer"]["healthcheck"]["test"])
    assert {tuple(_module(s).split(".")[:2]) for s in SERVICES.values()} <= {
        ("services", name) for name in ("router", "plant", "logger", "teleop", "trainer", "policy", "view",
                                        "foxglove_bridge")}
    assert SERVICES["foxglove-bridge"]["ports"] == ["127.0.0.1:8765:8765"]  # the Foxglove app's default
    writers = {name for name, s in SERVICES.items() for v in s.get("volumes", []) if not v.endswith(":ro")}
    assert writers == {"logger", "trainer"}  # demos are written by the logger only, models by the trainer only
    assert "volumes" not in SERVICES["policy"]  # the policy needs nothing but the bus
    # every healthcheck probe is a real module too
    for service in SERVICES.values():
        test = service["healthcheck"]["test"]
        if test[1:3] == ["python", "-m"]:
            assert importlib.util.find_spec(test[3]) is not None


def test_every_secret_is_made_by_mimic_secrets_and_each_service_gets_only_its_own(made):
    for name in SECRETS:
        assert secret_file(name, made).is_file(), f"secret {name}: {SECRETS[name]['file']} is not made"
    for name, service in SERVICES.items():
        env = compose_env(service)
        mounted = set(service.get("secrets", []))
        role = env.get("MIMIC_ZENOH_CREDENTIALS_FILE", "").removeprefix("/run/secrets/").removesuffix("_credentials")
        assert role, f"{name} logs in as no role"
        foreign = {s for s in mounted if s.endswith(("_credentials", "_tls_key")) and not s.startswith(role)}
        if name not in ROUTERS:
            assert not foreign, f"{name} ({role}) mounts others' secrets {foreign}"
        assert ("model_signing_key" in mounted) == (name == "trainer")
        assert ("trainer_token" in mounted) == (name == "trainer")
        assert ("zenoh_users" in mounted) == (name in ROUTERS)
        if env.get("MIMIC_HOST") == "0.0.0.0":
            assert all(port.startswith("127.0.0.1:") for port in service.get("ports", [])), name


DOCKERFILE = Path(__file__).resolve().parents[2] / "deploy" / "Dockerfile"
COMPOSE_TEXT = (Path(__file__).resolve().parents[2] / "docker-compose.yml").read_text()


def test_the_secrets_are_made_for_the_containers_user():
    """Compose mounts each secrets file as it is on the host and `mimic secrets` writes them 0600: every
    `mimic secrets` line the compose file offers must give them to the uid the Dockerfile's user runs as."""
    uid = re.search(r"useradd\b.*--uid (\d+)", DOCKERFILE.read_text())
    assert uid, "deploy/Dockerfile creates no user with a fixed uid"
    commands = re.findall(r"`?(mimic secrets [^`#]*?)(?:`|  #|$)", COMPOSE_TEXT.replace("\n  # ", " "), re.M)
    assert commands, "docker-compose.yml tells nobody how to make its secrets"
    for command in commands:
        assert f"--owner {uid.group(1)}" in command, f"{command!r} does not make the secrets readable by uid {uid[1]}"


@pytest.mark.parametrize("path", [DOCKERFILE, Path(__file__).resolve().parents[2] / "docker-compose.yml"])
def test_compose_is_spelt_as_the_v2_command(path):
    """`docker compose` (Compose v2), not the retired `docker-compose` binary; the file keeps its name."""
    old = [line for line in path.read_text().splitlines() if re.search(r"docker-compose(?!\.yml)", line)]
    assert not old, f"{path.name}: {old}"


def test_each_plant_and_teleop_logs_in_as_its_own_robot(made):
    """One login per robot (issue #31): a compose plant or teleop uses its MIMIC_ROBOT's credentials."""
    from services.security.auth import read_credentials

    per_robot = 0
    for name, service in SERVICES.items():
        env = compose_env(service)
        module = _module(service)
        if module not in ("services.plant", "services.teleop"):
            continue
        path = with_secrets(env, service, made)["MIMIC_ZENOH_CREDENTIALS_FILE"]
        role = module.removeprefix("services.")
        assert read_credentials(Path(path))[0] == f"{role}-{env['MIMIC_ROBOT']}", name
        per_robot += 1
    assert per_robot >= 4  # plant, plant-imitation, teleop, plant-fleet


def test_the_sweep_profile_is_a_dask_cluster_of_the_image_on_loopback():
    from tests.integration._compose import SWEEP_SERVICES

    scheduler, worker = SWEEP_SERVICES["dask-scheduler"], SWEEP_SERVICES["dask-worker"]
    assert set(SWEEP_SERVICES) == {"dask-scheduler", "dask-worker"}
    assert scheduler["command"][:2] == ["dask", "scheduler"] and scheduler["ports"] == ["127.0.0.1:8786:8786"]
    assert worker["command"][:3] == ["dask", "worker", "tcp://dask-scheduler:8786"]
    assert worker["command"][worker["command"].index("--nthreads") + 1] == "1"
    assert sweep.worker_environment().items() <= worker["environment"].items()  # the local cluster's settings
    assert {service["image"] for service in SWEEP_SERVICES.values()} == {SERVICES["router"]["image"]}
    assert all(service["profiles"] == ["sweep"] and "secrets" not in service for service in SWEEP_SERVICES.values())

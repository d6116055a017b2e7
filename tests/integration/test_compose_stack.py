"""docker-compose.yml's services run as compose would run them, without Docker: each with exactly its compose
environment and secrets (made by `mimic secrets --tls`), over mutual TLS with the router's access control. A
demonstration is recorded, a model trained with the token and loaded by the policy, which drives hex2."""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys

import httpx
import pytest
import zenoh

from services.clients.bus import locate_files, record_demonstrations, run_episode, wait_for_policy_model
from services.clients.trainer import TrainerClient
from services.launcher import alive_services
from services.security.local import LocalSecrets
from services.zenoh_util import client_config

from ._compose import DEFAULT_SERVICES as SERVICES, compose_env, with_secrets
from .conftest import free_port, wait_for

pytestmark = pytest.mark.slow  # the whole compose stack over mutual TLS: a recording, a fit and a policy episode


def _local(env: dict[str, str], port: int, data, http_port: int) -> dict[str, str]:
    """The container's addresses made loopback ones: the router service, the data volume, the HTTP port."""
    out = {key: value.replace("router:7447", f"127.0.0.1:{port}").replace("0.0.0.0:7447", f"127.0.0.1:{port}")
           for key, value in env.items()}
    out["MIMIC_DATA_DIR"] = str(data)
    if "MIMIC_PORT" in out:
        out |= {"MIMIC_PORT": str(http_port), "MIMIC_HOST": "127.0.0.1"}
    return out


def test_the_compose_services_work_together_over_mutual_tls(tmp_path):
    secrets = LocalSecrets.create(tmp_path / "deploy" / "secrets", tls=True, mtls=True)
    port, data = free_port(), tmp_path / "data"
    ports = {name: free_port() for name in SERVICES}
    base = {key: value for key, value in os.environ.items() if not key.startswith("MIMIC_")}
    envs = {name: base | {"PYTHONUNBUFFERED": "1"} |
            _local(with_secrets(compose_env(service), service, secrets.directory), port, data, ports[name])
            for name, service in SERVICES.items()}
    with contextlib.ExitStack() as stack:
        for name, service in SERVICES.items():
            log = stack.enter_context(open(tmp_path / f"{name}.log", "w"))
            child = subprocess.Popen([sys.executable, *service["command"][1:]], env=envs[name], stdout=log,
                                     stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, start_new_session=True)
            stack.callback(lambda child=child: (child.terminate(), child.wait(10)))
        auth = secrets.auth("experiment")
        session = stack.enter_context(zenoh.open(client_config([f"tls/127.0.0.1:{port}"], wait_seconds=30.0,
                                                               auth=auth)))
        wait_for(lambda: {"router", "plant", "logger", "teleop", "trainer", "foxglove_bridge"} <= alive_services(
            session, "hex1"), 90, "the hex1 services")
        wait_for(lambda: {"plant", "policy"} <= alive_services(session, "hex2"), 60, "the hex2 plant and policy")
        for name, service in SERVICES.items():  # every compose healthcheck passes in its service's environment
            test = service["healthcheck"]["test"][1:]
            probe = [sys.executable, *test[1:]] if test[0] == "python" else test
            probe = [arg.replace("8000", str(ports[name])).replace("8080", str(ports[name])) for arg in probe]
            assert subprocess.run(probe, env=envs[name], capture_output=True, timeout=60).returncode == 0, name

        results = record_demonstrations(session, "hex1", "default", [0, 1], progress=None)
        locate_files(session, "hex1", results)
        assert [r["outcome"] for r in results] == ["goal", "goal"]
        url = f"http://127.0.0.1:{ports['trainer']}"
        assert httpx.post(f"{url}/v1/training-jobs", json={}).status_code == 401
        with TrainerClient(url, token=secrets.trainer_token) as trainer:
            model_id = trainer.train({})
        wait_for_policy_model(session, "hex2", model_id)
        episode = run_episode(session, "hex2", "default", seed=7, timeout=90.0)
        assert episode.commands and all(c.source == "policy" for c in episode.commands)
        assert episode.outcome.kind == "goal", episode.outcome
        assert httpx.get(f"http://127.0.0.1:{ports['view']}/stats").status_code == 200

"""A bus over two routers (README "Two hosts"): router B links to router A's listen endpoint over TLS; the plants,
logger and expert teleop on A, the trainer and a policy worker on B, access control and credentials on both."""

from __future__ import annotations

import contextlib

import pytest
import zenoh

from services.clients import bus
from services.clients.trainer import TrainerClient
from services.launcher import Supervisor
from services.security.local import LocalSecrets
from services.zenoh_util import client_config
from tests.integration.conftest import free_port

pytestmark = pytest.mark.slow  # a closed-loop episode across two routers


def test_a_robot_on_one_router_is_driven_by_a_worker_on_the_other(tmp_path):
    secrets = LocalSecrets.create(tmp_path / "secrets", tls=True)
    robot_side, controller_side = (f"tls/127.0.0.1:{free_port()}" for _ in range(2))
    trainer_port = free_port()
    worker_env = {"MIMIC_POLICY": "off", "MIMIC_POLICY_MAP": "hex2=bayes", "MIMIC_WORKER_ID": "controller-1",
                  "MIMIC_PORT": str(trainer_port)}
    with contextlib.ExitStack() as stack:
        def group(endpoint: str, robot: str, names: list[str], **env: str) -> Supervisor:
            supervisor = stack.enter_context(Supervisor(endpoint, robot, tmp_path, extra_env=env, echo=False,
                                                        secrets=secrets))
            supervisor.start(names)
            supervisor.wait_alive(timeout=120.0)
            return supervisor

        group(robot_side, "hex1", ["router"])
        controller = group(controller_side, "hex1", ["router"], MIMIC_ZENOH_ROUTER_CONNECT=robot_side)
        group(robot_side, "hex1", ["plant", "logger", "teleop"])
        group(robot_side, "hex2", ["plant"])
        group(controller_side, "hex1", ["trainer"], **worker_env)
        group(controller_side, "controller-1", ["policy"], **worker_env)
        # the test itself watches from the robot side: everything it sees of the policy crossed the link
        session = stack.enter_context(zenoh.open(client_config([robot_side], wait_seconds=30.0,
                                                               auth=controller.client_auth)))
        demos = bus.record_demonstrations(session, "hex1", "default", seeds=[0, 1], progress=None)
        bus.locate_files(session, "hex1", demos)
        trainer = stack.enter_context(TrainerClient(f"http://127.0.0.1:{trainer_port}", token=secrets.trainer_token))
        trainer.wait_healthy()
        model_id = trainer.train({"demos": [d["id"] for d in demos if d["id"]]}, timeout=300.0)
        bus.wait_for_policy_model(session, "controller-1", model_id)
        log = bus.run_episode(session, "hex2", "default", seed=7, timeout=120.0)
    assert log.outcome is not None and log.outcome.kind in {"goal", "collision", "help", "timeout"}
    assert log.commands and all(command.source == "policy" for command in log.commands)
    assert log.steps_by("policy") == len(log.measured_poses()) - 1  # every step the worker's, none lost on the way

"""No process that `mimic experiment`, `evaluate`, `improve` or `fleet` starts outlives its supervisor's SIGKILL
(issue #31; `mimic up` and `record`: test_launcher.py). Each command is killed once everything it starts runs:
every process below it then (its services, the trainer's pool and manager, ...) must be gone within seconds."""

from __future__ import annotations

import os
import signal
import sys

import pytest

from .conftest import Streamed, children_of, descendants, wait_for
from .test_launcher import assert_all_gone_soon

pytestmark = pytest.mark.slow  # mimic experiment, evaluate, improve and fleet started and SIGKILLed mid-run

MIMIC = [sys.executable, "-m", "services.cli"]


def kill_once_running(command: Streamed, services: set[str], said: str, timeout: float = 300.0) -> None:
    """Wait until ``command`` runs the ``services`` (as its children) and has said ``said``, SIGKILL it, and check
    that every process below it is gone soon after."""
    try:
        wait_for(lambda: command.said(said) or command.process.poll() is not None, timeout, f"{said!r}")
        assert command.process.poll() is None, "".join(command.err)[-3000:]
        assert services <= set(children_of(command.pid)), (children_of(command.pid), "".join(command.err)[-3000:])
        everyone = descendants(command.pid)
        assert len(everyone) >= len(services)
        os.kill(command.pid, signal.SIGKILL)
        command.wait(10)
        assert_all_gone_soon(everyone)
    finally:
        command.kill()


def test_no_child_of_experiment_outlives_its_sigkill(tmp_path):
    experiment = Streamed([*MIMIC, "experiment", "--runs", "1", "--demos", "1", "--policies", "knn",
                           "--data", str(tmp_path / "data"), "--out", str(tmp_path / "out")])
    # the evaluation's plant, logger and policy beside the recording stack and the trainer (its pool has fitted)
    kill_once_running(experiment, {"router", "plant", "logger", "teleop", "trainer", "policy"},
                      "loaded by the policy")




def test_no_child_of_evaluate_outlives_its_sigkill(trained, tmp_path):
    group, data, url, model_id = trained
    evaluate = Streamed([*MIMIC, "evaluate", "--model", model_id, "--runs", "3", "--policies", "bayes,knn",
                         "--course", "default",
                         "--endpoint", group.endpoint, "--trainer", url, "--data", str(data),
                         "--out", str(tmp_path / "out")])
    kill_once_running(evaluate, {"plant", "logger", "policy"}, "loaded by the policy")
    assert group.children["router"].poll() is None  # the services it did not start run on


def test_no_child_of_improve_outlives_its_sigkill(tmp_path):
    improve = Streamed([*MIMIC, "improve", "--demos", "1", "--rounds", "0", "--runs", "1",
                        "--data", str(tmp_path / "data"), "--out", str(tmp_path / "out")])
    kill_once_running(improve, {"router", "plant", "logger", "teleop", "trainer", "policy"},
                      "recording 1 initial demonstration")


def test_no_child_of_fleet_outlives_its_sigkill():
    fleet = Streamed([*MIMIC, "fleet", "--robots", "2", "--workers", "2", "--runs", "3", "--demos", "3"])
    kill_once_running(fleet, {"router", "plant", "policy"}, "fleet up after")

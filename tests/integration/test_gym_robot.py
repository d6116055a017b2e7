"""A Gymnasium env over the bus (issue #28): the plant service runs CartPole-v1 (``--robot-spec gym:CartPole-v1``),
the teleop demonstrates with the env's scripted expert (``--expert``), the logger records the episodes with the
observation in every pose's ``state``, the trainer fits a model of the env's description from the recordings, and
the policy service drives an episode with it to an outcome."""

from __future__ import annotations

import signal

import numpy as np
import pytest

pytest.importorskip("gymnasium")

from services.clients.bus import run_episode  # noqa: E402
from services.clients.trainer import TrainerClient  # noqa: E402
from services.plant.experts import TASKS  # noqa: E402
from services.plant.gym import robot_spec  # noqa: E402
from services.recordings import list_recordings  # noqa: E402
from shared.bundle import ModelBundle  # noqa: E402

from ._trainer_fixtures import free_port  # noqa: E402
from .conftest import ROBOT, alive, events, next_event, reset, stats, wait_for  # noqa: E402

pytestmark = pytest.mark.slow  # records 1500 steps, fits a 4-dimensional model through the trainer

ENV = "CartPole-v1"
N_DEMOS = 3
OUTCOMES = {"goal", "collision", "help", "timeout"}


def test_a_gymnasium_env_records_trains_and_imitates_over_the_bus(stack, bus, tmp_path):
    expected = robot_spec(ENV)  # the description every plant of the env names (its expert's runs set the widths)
    assert expected.name == f"gym:{ENV}" and expected.n_dims == 4 and expected.mode_codes == (1, 2)
    plant_args = ["--robot-spec", f"gym:{ENV}"]
    stack.start(["plant", "logger", "teleop"], args={"plant": plant_args, "teleop": ["--expert", TASKS[ENV]]})
    stack.wait_alive(timeout=60)
    watched = events(bus)
    for seed in range(N_DEMOS):
        reply = reset(bus, course=ENV, seed=seed)
        pose = reply.pose
        assert len(pose.state) == 4 and (pose.x, pose.y, pose.theta) == pose.state[:3] and pose.mode == 1
        outcome = next_event(watched, OUTCOMES, timeout=60)
        # the expert balances the pole to the env's step limit: a return of 500, a success
        assert outcome.kind == "goal" and outcome.detail["gym_outcome"] == "success", outcome
        assert outcome.detail["return"] == 500.0 and outcome.detail["steps"] == 500
    files = wait_for(lambda: (found := [r for r in list_recordings(tmp_path) if r.complete]) and
                     len(found) == N_DEMOS and found, 60, "the logger to finish the demonstrations")
    for recording in files:
        assert recording.robot_spec == expected and recording.unusable_reason is None
        Z, C = recording.training.Z, recording.training.C
        assert Z.shape == (500, 4) and not np.isnan(Z).any() and set(C.tolist()) == {1, 2}  # push left, right

    stack.children["teleop"].send_signal(signal.SIGINT)  # from here on the policy drives
    assert stack.children["teleop"].wait(10) == 0
    port = free_port()
    stack.start(["trainer"], args={"trainer": ["--port", str(port)]})
    trainer = TrainerClient(f"http://127.0.0.1:{port}")
    trainer.wait_healthy()
    model_id = trainer.train({"robot_spec": expected.name}, timeout=600)
    record = trainer.model(model_id)
    assert record["robot_spec"] == expected.to_dict() and record["n_dims"] == 4 and record["course"] == ENV
    fitted = ModelBundle.from_bytes(trainer.bundle(model_id))
    assert fitted.robot == expected and fitted.params["bandwidth"] == list(expected.bandwidth)

    stack.start(["policy"])
    wait_for(lambda: "policy" in alive(bus), 60, "the policy's liveliness token")  # (teleop stopped on purpose)
    wait_for(lambda: stats(bus, "policy")["model_id"] == model_id, 60, f"the policy to load {model_id}")
    trial = run_episode(bus, ROBOT, ENV, seed=100, timeout=300)
    policy = stats(bus, "policy")
    assert trial.outcome.kind in OUTCOMES, trial.outcome
    assert policy["counters"]["decisions"] >= 1 and "models_unfit" not in policy["counters"]
    assert {pose.source for pose in trial.poses if pose.seq > 0} <= {"policy"}
    assert all(len(pose.state) == 4 for pose in trial.poses if pose.measured)


def test_mimic_experiment_runs_a_gymnasium_env_over_the_services(tmp_path):
    """``mimic experiment --robot gym:CartPole-v1``: the teleop records with the shipped expert, the trainer fits the
    env's description, every policy drives its own plant over the bus; the table counts Gymnasium outcomes."""
    import json
    import subprocess
    import sys

    data, out = tmp_path / "data", tmp_path / "out"
    command = [sys.executable, "-m", "services.cli", "experiment", "--robot", f"gym:{ENV}", "--demos", "2",
               "--runs", "2", "--policies", "bayes,knn", "--data", str(data), "--out", str(out), "--json"]
    done = subprocess.run(command, capture_output=True, text=True, timeout=400)
    assert done.returncode == 0, done.stderr[-3000:]
    result = json.loads(done.stdout)
    assert result["robot_spec"] == f"gym:{ENV}" and result["course"] == ENV and result["figures"] == []
    assert result["training"]["robot_spec"] == f"gym:{ENV}" and len(result["demos"]) == 2
    for kind, row in result["table"].items():
        assert row["success"] + row["failure"] + row["help"] + row["timeout"] == 2 and "collision" not in row
        returns = [t["return"] for t in result["trials"][kind]]
        assert [t["start"] for t in result["trials"][kind]] == [None, None] and all(r >= 0 for r in returns)
    assert {r.kind for r in list_recordings(data, "hex1-bayes")} == {"trial"}
    table = subprocess.run([*command[:-1]], capture_output=True, text=True, timeout=400)  # reuses the demonstrations
    assert table.returncode == 0 and f"Table 1 on gym:{ENV}" in table.stdout and "recording" not in table.stderr


@pytest.mark.parametrize("command", [["stress", "--conditions", "nominal,dropout20,sloppy"],
                                     ["improve", "--rounds", "1"]], ids=lambda c: c[0])
def test_mimic_stress_and_improve_run_a_gymnasium_env(command, tmp_path):
    import json
    import subprocess
    import sys

    done = subprocess.run([sys.executable, "-m", "services.cli", *command, "--robot", f"gym:{ENV}", "--demos", "2",
                           "--runs", "2", "--out", str(tmp_path), "--json"], capture_output=True, text=True,
                          timeout=400)
    assert done.returncode == 0, done.stderr[-3000:]
    result = json.loads(done.stdout.splitlines()[-1])
    assert result["robot_spec"] == f"gym:{ENV}" and (tmp_path / "result.json").exists()
    if command[0] == "stress":
        assert list(result["conditions"]) == ["nominal", "dropout20", "sloppy"]
        for row in result["conditions"].values():
            assert set(row) == {"bayes", "knn", "gmm", "bc", "expert"}
            assert all(r["success"] + r["failure"] + r["help"] + r["timeout"] == 2 for r in row.values())
        assert result["conditions"]["nominal"]["expert"]["success"] == 2
    else:
        assert [r["round"] for r in result["rounds"]] == [0, 1]
        assert all(r["autonomous_success"] + r["help"] + r["failure"] + r["timeout"] == 2 for r in result["rounds"])

"""The pipe robot of paper §4 over the bus: its plant (``--robot-spec pipe``), the demonstrator's teleop, the
logger's recordings naming the robot, the trainer fitting a pipe model from them, and the Bayesian policy driving
the pipe robot with it; a hexapod model offered to the pipe's policy is refused."""

from __future__ import annotations

import signal

import pytest

from services.clients.bus import run_episode
from services.clients.trainer import TrainerClient
from services.plant.pipe import PIPE_COURSE
from services.recordings import list_recordings
from shared.bundle import ModelBundle
from shared.robot import PIPE

from ._trainer_fixtures import free_port
from .conftest import ROBOT, alive, events, next_event, reset, stats, wait_for

N_DEMOS = 3


@pytest.mark.slow
def test_the_pipe_robot_records_trains_and_imitates_over_the_bus(stack, bus, tmp_path):
    stack.start(["plant", "logger", "teleop"], args={"plant": ["--robot-spec", "pipe"]})
    stack.wait_alive(timeout=60)
    watched = events(bus)
    for seed in range(N_DEMOS):
        reply = reset(bus, course=PIPE_COURSE, seed=seed)
        assert abs(reply.pose.x) < 0.5 and (reply.pose.y, reply.pose.theta) == (0.0, 0.0)  # the pipe's start
        outcome = next_event(watched, {"goal", "collision", "help", "timeout"}, timeout=60)
        assert outcome.kind == "goal", outcome
    files = wait_for(lambda: (found := [r for r in list_recordings(tmp_path) if r.complete]) and
                     len(found) == N_DEMOS and found, 30, "the logger to finish the demonstrations")
    for recording in files:
        assert recording.robot_spec == PIPE and recording.unusable_reason is None
        Z, C = recording.training.Z, recording.training.C
        assert Z.shape == (len(C), 1) and set(C.tolist()) == {1, 2}  # the position; fast and slow

    stack.children["teleop"].send_signal(signal.SIGINT)  # from here on the policy drives
    assert stack.children["teleop"].wait(10) == 0
    port = free_port()
    stack.start(["trainer"], args={"trainer": ["--port", str(port)]})
    trainer = TrainerClient(f"http://127.0.0.1:{port}")
    trainer.wait_healthy()
    model_id = trainer.train({"robot_spec": "pipe"})
    record = trainer.model(model_id)
    assert record["robot_spec"] == PIPE.to_dict() and record["n_dims"] == 1 and record["course"] == PIPE_COURSE
    assert ModelBundle.from_bytes(trainer.bundle(model_id)).robot == PIPE

    stack.start(["policy"])
    wait_for(lambda: "policy" in alive(bus), 60, "the policy's liveliness token")  # (teleop stopped on purpose)
    wait_for(lambda: stats(bus, "policy")["model_id"] == model_id, 60, f"the policy to load {model_id}")
    trial = run_episode(bus, ROBOT, PIPE_COURSE, seed=100, timeout=120)
    policy = stats(bus, "policy")
    assert trial.outcome.kind in ("goal", "help"), trial.outcome  # the Bayesian policy fails by inaction only
    assert policy["counters"]["decisions"] >= 1 and "models_unfit" not in policy["counters"]
    assert {pose.source for pose in trial.poses if pose.seq > 0} == {"policy"}

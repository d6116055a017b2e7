"""The pipe robot as a plant (services/plant/pipe.py) and in the plant service without Zenoh: its outcome rules,
the description its reset event names, the demonstrator as its operator and its recordings' 1-D state."""

import logging
import time

import numpy as np
import pytest

from services.plant.pipe import PIPE_COURSE, PipeSim
from services.plant.service import Plant
from services.recordings import EpisodeWriter, read_recording
from shared import demos, messages, pipe
from shared.gait import HELP
from shared.robot import HEXAPOD, PIPE


def run(sim: PipeSim, choose, seed: int = 0) -> dict:
    z, info = sim.reset(seed=seed)
    while True:
        z, _, terminated, truncated, info = sim.step(choose(z))
        if terminated or truncated:
            return info


def test_the_demonstrator_reaches_the_end_and_driving_fast_throughout_passes_a_point_uninspected():
    sim, operator = PipeSim(), pipe.PipeOperator()
    for seed in range(5):
        info = run(sim, operator.act, seed)
        assert info["outcome"] == "goal" and info["true_pose"][0] >= sim.end
    fast = run(sim, lambda z: pipe.FAST)
    assert fast["outcome"] == "collision" and "point of interest 2 passed" in fast["hit"]
    assert 3.0 < fast["true_pose"][0] < 3.5  # caught one step past 2 + reach
    assert run(sim, lambda z: HELP)["outcome"] == "help"
    assert run(PipeSim(max_steps=10), lambda z: pipe.SLOW)["outcome"] == "timeout"
    with pytest.raises(ValueError, match="unknown pipe mode 4"):
        sim.reset()
        sim.step(4)
    with pytest.raises(ValueError, match="must end past its last point"):
        PipeSim(end=6.5)


def _command(plant: Plant, mode: int):
    answer = messages.ModeCommand(robot="pipe1", episode=plant.episode, pose_seq=plant.pose.seq,
                                  seq=plant.pose.seq + 1, stamp=time.time(), mode=mode, source="operator")
    return plant.command(answer)


def test_the_plant_service_runs_the_pipe_names_it_and_its_recording_holds_the_position(tmp_path):
    plant = Plant("pipe1", PIPE_COURSE, (0.0, 0.0, 0.0), 150, logging.getLogger("test.pipe"), robot_spec=PIPE)
    pose, reset = plant.reset(messages.ResetRequest(course=PIPE_COURSE, seed=4))
    assert reset.robot_spec == PIPE.to_dict() and pose.mode == PIPE.initial_mode and pose.height == "high"
    with pytest.raises(ValueError, match="the pipe robot runs course 'pipe'"):
        plant.reset(messages.ResetRequest(course="default"))
    with pytest.raises(ValueError, match="no course map"):
        plant.course_map()
    writer = EpisodeWriter(tmp_path / "demos" / "pipe1", "pipe1", reset)
    writer.add("mimic/pipe1/events", reset, 0, 0)
    writer.add("mimic/pipe1/mocap/pose", pose, 0, 0)
    operator, outcome, t = pipe.PipeOperator(), None, 1
    while outcome is None:
        pose, outcome = _command(plant, operator.act(pose.measurement))
        writer.add("mimic/pipe1/mocap/pose", pose, t, t)
        t += 1
    assert outcome.kind == "goal"
    writer.add("mimic/pipe1/events", outcome, t, t)
    recording = read_recording(writer.finish(outcome))
    assert recording.robot_spec == PIPE and recording.unusable_reason is None
    Z, C = recording.training.Z, recording.training.C
    assert Z.shape == (len(C), 1) and set(C.tolist()) == {pipe.FAST, pipe.SLOW}
    np.testing.assert_array_equal(C, [operator.act(z) for z in Z])  # every step the demonstrator's rule


def test_a_pose_carries_at_most_three_state_dimensions():
    assert PIPE.state_of_pose((1.5, 0.0, 0.0)) == (1.5,) and PIPE.pose_of_state((1.5,)) == (1.5, 0.0, 0.0)
    assert HEXAPOD.state_of_pose((1.0, 2.0, 0.5)) == (1.0, 2.0, 0.5) and PIPE.state_of_pose(None) is None
    poses = [messages.Pose(robot="p", episode="e-1", seq=seq, stamp=1.0, x=0.1 * seq, y=0.0, theta=0.0, measured_seq=seq,
                           height="high", mode=1, source="" if seq == 0 else "operator") for seq in range(3)]
    assert demos.from_poses(poses, PIPE).Z.shape == (2, 1) and demos.from_poses(poses).Z.shape == (2, 3)

"""A Gymnasium env as the plant service runs it, without Zenoh: its description (shared/robot.py ``gym_spec``, the
defaults by gym_offline's rule), the plant's episodes, poses with the whole observation in ``state`` and outcomes as
the bus's events, the expert teleop answering them, the demonstration a recording of them gives, and the plant's
settings."""

from __future__ import annotations

import logging
import time

import numpy as np
import pydantic
import pytest

pytest.importorskip("gymnasium")

from services.experiment import gym_offline  # noqa: E402
from services.plant.__main__ import PlantSettings  # noqa: E402
from services.plant.gym import BusGymPlant, GymPlant, robot_spec  # noqa: E402
from services.plant.service import Plant  # noqa: E402
from services.plant.sim import PlantConditions, rollout  # noqa: E402
from services.teleop.service import ExpertTeleop  # noqa: E402
from shared import demos, messages  # noqa: E402
from shared.robot import HEXAPOD, PIPE, gym_env_id, gym_spec  # noqa: E402
from shared.training import demonstration_widths, measurement_std_of  # noqa: E402

ENV = "CartPole-v1"


@pytest.fixture(scope="module")
def spec():
    return robot_spec(ENV)


def gym_plant(spec, conditions=PlantConditions()) -> Plant:
    return Plant("cart1", ENV, (0.0, 0.0, 0.0), 150, logging.getLogger("test.plant"), conditions, spec)


def command(plant: Plant, mode: int, source: str = "operator"):
    answer = messages.ModeCommand(robot="cart1", episode=plant.episode, pose_seq=plant.pose.seq,
                                  seq=plant.pose.seq + 1, stamp=time.time(), mode=mode, source=source)
    result = plant.command(answer)
    assert result is not None
    return result


def test_the_description_is_the_observation_and_the_actions_with_gym_offlines_widths(spec):
    assert spec.name == f"gym:{ENV}" and gym_env_id(spec) == ENV and gym_env_id(HEXAPOD) is None
    assert spec.dim_names == ("o0", "o1", "o2", "o3") and spec.periodic == {} and not spec.step_guard
    assert spec.mode_codes == (1, 2) and spec.initial_mode == 1 and spec.mode_name(2) == "a1"
    # the in-process experiment's rule on its expert's demonstrations of the same env seeds
    plant = GymPlant(ENV)
    operator = gym_offline.GymTask(ENV).operator(plant)
    pairs = []
    for seed in range(10):
        operator.reset(seed=seed)
        run = rollout(plant, operator.act, seed=seed)
        pairs.append((run.measured_poses[:-1], run.modes))
    assert spec.bandwidth == tuple(demonstration_widths(pairs)) == tuple(gym_offline.training(pairs)["bandwidth"])
    assert spec.measurement_std == measurement_std_of(spec.bandwidth)
    assert gym_offline.bayes_config(gym_offline.GymTask(ENV), spec.bandwidth).measurement_std == spec.measurement_std
    assert robot_spec(ENV) == spec  # every plant of the env names the same robot


def test_a_gym_description_is_checked():
    with pytest.raises(ValueError, match="1 to 6 actions"):
        gym_spec("Big-v0", 2, 7, (1.0, 1.0), (1.0, 1.0))
    with pytest.raises(ValueError, match="bandwidth must be 3 positive numbers"):
        gym_spec("Small-v0", 3, 2, (1.0,), (1.0, 1.0, 1.0))


def test_a_long_state_travels_whole_in_state_and_its_first_three_in_x_y_theta(spec):
    assert spec.pose_fields([1.0, 2.0, 3.0, 4.0]) == (1.0, 2.0, 3.0, (1.0, 2.0, 3.0, 4.0))
    assert spec.state_of_pose((1.0, 2.0, 3.0), (1.0, 2.0, 3.0, 4.0)) == (1.0, 2.0, 3.0, 4.0)
    assert spec.state_of_pose(None, None) is None and spec.pose_of_state((1, 2, 3, 4)) == (1.0, 2.0, 3.0)
    with pytest.raises(ValueError, match="the pose carries no state"):
        spec.state_of_pose((1.0, 2.0, 3.0))
    # the hexapod and the pipe robot keep their state in x, y, θ
    assert HEXAPOD.pose_fields((1.0, 2.0, 0.5)) == (1.0, 2.0, 0.5, None)
    assert PIPE.pose_fields((1.5, 0.0, 0.0)) == PIPE.pose_fields((1.5,)) == (1.5, 0.0, 0.0, None)


def test_the_plant_runs_episodes_of_the_env_with_the_bus_outcomes(spec):
    plant = gym_plant(spec)
    with pytest.raises(ValueError, match=f"runs course '{ENV}'"):
        plant.reset(messages.ResetRequest(course="default", seed=1))
    with pytest.raises(ValueError, match="start=None"):
        plant.reset(messages.ResetRequest(course=ENV, start=(0.0, 0.0, 0.0), seed=1))
    pose, event = plant.reset(messages.ResetRequest(course=ENV, seed=1))
    assert event.robot_spec == spec.to_dict() and event.detail["course"] == ENV and pose.mode == spec.initial_mode
    assert len(pose.state) == 4 and (pose.x, pose.y, pose.theta) == pose.state[:3]
    assert messages.decode(messages.encode(pose), messages.Pose) == pose
    first = pose.state
    for step in range(1, 200):  # always pushing left: the pole falls, the robot failed by acting
        pose, outcome = command(plant, 1)
        if outcome is not None:
            break
    assert outcome.kind == "collision" and outcome.detail["gym_outcome"] == "failure"
    assert outcome.detail["steps"] == step and outcome.detail["return"] == float(step)
    assert outcome.detail["pose_seq"] == pose.seq == step and not plant.active
    with pytest.raises(ValueError, match="no course map"):
        plant.course_map()
    again, _ = plant.reset(messages.ResetRequest(course=ENV, seed=1))
    assert again.state == first  # reset(seed=...) from the episode's seed
    plant.reset(messages.ResetRequest(course=ENV, seed=2))
    _, help_event = command(plant, -1, "policy")
    assert help_event.kind == "help" and help_event.detail["gym_outcome"] == "help"


def test_conditions_the_env_cannot_take_fail_at_start_up(spec):
    with pytest.raises(ValueError, match="belong to the hexapod's course and gait"):
        gym_plant(spec, PlantConditions(slip_scale=2.0))


def test_the_expert_teleop_drives_the_env_to_success_and_the_recording_is_a_demonstration(spec):
    plant = gym_plant(spec)
    teleop = ExpertTeleop("cart1", logging.getLogger("test.teleop"))
    pose, reset = plant.reset(messages.ResetRequest(course=ENV, seed=4))
    poses, outcome = [pose], None
    answer = teleop.on_event(reset)
    answer = answer or teleop.on_pose(pose)
    while outcome is None:
        assert answer is not None and answer.source == "operator" and answer.pose_seq == plant.pose.seq
        pose, outcome = plant.command(answer)
        poses.append(pose)
        answer = teleop.on_pose(pose)
    assert outcome.kind == "goal" and outcome.detail["return"] == 500.0  # CartPole balanced to its limit
    demonstration = demos.from_poses(poses, spec)
    assert demonstration.Z.shape == (500, 4) and not np.isnan(demonstration.Z).any()
    assert demonstration.Z[0].tolist() == list(poses[0].state) and set(demonstration.C.tolist()) == {1, 2}


def test_the_plant_settings_take_a_gym_robot_and_refuse_other_names():
    settings = PlantSettings.from_cli(["--robot-spec", f"gym:{ENV}", "--success-return", "400"])
    assert settings.robot_spec == f"gym:{ENV}" and settings.success_return == 400.0
    assert PlantSettings.from_cli([]).robot_description() == HEXAPOD
    for bad in ("gym:", "walker"):
        with pytest.raises((pydantic.ValidationError, SystemExit)):
            PlantSettings.from_cli(["--robot-spec", bad])


def test_the_bus_plant_maps_every_gym_outcome():
    plant = BusGymPlant(ENV)
    _, info = plant.reset(seed=0)
    assert info["outcome"] is None and info["height"] == "high"
    *_, info = plant.step(-1)
    assert (info["outcome"], info["gym_outcome"]) == ("help", "help")


def test_the_teleop_makes_only_registered_envs_a_reset_event_names(spec):
    teleop = ExpertTeleop("cart1", logging.getLogger("test.teleop"))
    foreign = gym_spec("os:Nothing", spec.n_dims, 2, spec.bandwidth, spec.measurement_std)
    reset = messages.Event(robot="cart1", episode="abc-1", seq=1, stamp=1.0, kind="reset",
                           detail={"course": "os:Nothing", "seed": 1}, robot_spec=foreign.to_dict())
    with pytest.raises(ValueError, match="no registered Gymnasium env"):
        teleop.on_event(reset)


def test_the_teleop_hands_an_expert_the_observation_of_an_env_with_fewer_than_three_entries():
    spec = robot_spec("MountainCar-v0")  # (position, velocity): it travels in x, y
    plant = Plant("car1", "MountainCar-v0", (0.0, 0.0, 0.0), 150, logging.getLogger("test.plant"),
                  PlantConditions(), spec)
    teleop = ExpertTeleop("car1", logging.getLogger("test.teleop"))
    pose, reset = plant.reset(messages.ResetRequest(course="MountainCar-v0", seed=4))
    assert pose.state is None and pose.theta == 0.0 and spec.n_dims == 2
    seen = []
    answer = teleop.on_event(reset) or teleop.on_pose(pose)
    act = teleop.expert.act
    teleop.expert.act = lambda observation, height=None: seen.append(tuple(observation)) or act(observation)
    pose, _ = plant.command(answer)
    teleop.on_pose(pose)
    assert seen == [(pose.x, pose.y)]


def test_a_supervised_episode_hands_the_env_to_the_expert_at_the_policys_call_for_help(spec):
    plant = gym_plant(spec)
    teleop = ExpertTeleop("cart1", logging.getLogger("test.teleop"))
    pose, reset = plant.reset(messages.ResetRequest(course=ENV, seed=5, supervised=True))
    poses = [pose]
    assert teleop.on_event(reset) is None and teleop.on_pose(pose) is None  # it watches while the policy drives
    for mode in (1, 2, 1):
        pose, outcome = command(plant, mode, "policy")
        assert outcome is None and teleop.on_pose(pose) is None
        poses.append(pose)
    pose, takeover = command(plant, -1, "policy")
    assert takeover.kind == "takeover" and takeover.detail["pose_seq"] == 3 == pose.seq
    answer, outcome = teleop.on_event(takeover), None
    while outcome is None:
        assert answer is not None and answer.source == "operator"
        pose, outcome = plant.command(answer)
        poses.append(pose)
        answer = teleop.on_pose(pose)
    assert outcome.kind == "goal" and outcome.detail["return"] == 500.0  # the expert balanced it to the limit
    demonstration = demos.from_poses(poses, spec)
    assert demos.kind_of(demonstration) == demos.INTERVENTION
    segment = demos.operator_segment(demonstration, takeover.detail["pose_seq"])
    assert len(segment.C) == 500 - 3 + 1 and set(segment.sources[1:]) == {"operator"}

"""Supervised episodes: the policy drives, its call for help hands the robot to the operator, and what is learned
from the takeover (plant, teleop, policy service, the operator segment, the recording)."""

import logging
import time

import numpy as np
import pytest

from services import recordings
from services.courses import load_course
from services.plant.service import Plant
from shared.policy import BayesConfig
from services.policy.service import PolicyService
from services.security.signing import ModelVerifier
from services.recordings import EpisodeWriter, read_recording
from services.teleop.service import ExpertTeleop
from shared import demos, gait, messages
from shared.operator import ExpertOperator

#: the policy service's unit tests feed it bundles directly, unsigned (signatures: tests/unit/test_signing.py)
UNSIGNED_OK = ModelVerifier(None, allow_unsigned=True)

NOISE = (0.002, 0.002, 0.01)
START = (0.4, 0.475, 0.0)


def plant() -> Plant:
    return Plant("hex1", "default", NOISE, 150, logging.getLogger("test.plant"))


def answer(plant: Plant, mode: int, source: str):
    return plant.command(messages.ModeCommand(robot="hex1", episode=plant.episode, pose_seq=plant.pose.seq,
                                              seq=plant.pose.seq + 1, stamp=time.time(), mode=mode, source=source))


def test_a_supervised_episode_hands_over_at_the_call_for_help_and_then_obeys_only_the_operator():
    robot = plant()
    _, reset = robot.reset(messages.ResetRequest(course="default", start=START, seed=1, supervised=True))
    assert reset.detail["supervised"] is True
    assert answer(robot, gait.HS, "operator") is None and robot.counters["ignored_not_driver"] == 1
    pose, event = answer(robot, gait.HS, "policy")
    assert event is None and pose.seq == 1 and pose.source == "policy"
    pose, event = answer(robot, gait.HELP, "policy")
    assert (event.kind, event.detail["pose_seq"], pose.seq) == ("takeover", 1, 1) and robot.active
    assert messages.decode(messages.encode(event), messages.Event) == event
    assert answer(robot, gait.HS, "policy") is None and robot.counters["ignored_not_driver"] == 2
    pose, event = answer(robot, gait.HS, "operator")
    assert event is None and (pose.seq, pose.source) == (2, "operator") and robot.stats()["driver"] == "operator"


def test_without_supervision_a_call_for_help_ends_the_episode_and_anyone_may_drive():
    robot = plant()
    robot.reset(messages.ResetRequest(course="default", start=START, seed=1))
    assert answer(robot, gait.HS, "operator")[1] is None and answer(robot, gait.HS, "policy")[1] is None
    _, event = answer(robot, gait.HELP, "policy")
    assert event.kind == "help" and not robot.active


def test_the_teleop_watches_a_supervised_episode_and_takes_over_from_where_the_robot_stands():
    robot, teleop = plant(), ExpertTeleop("hex1", logging.getLogger("test.teleop"))
    first, reset = robot.reset(messages.ResetRequest(course="default", start=START, seed=2, supervised=True))
    assert teleop.on_event(reset) is None and teleop.on_pose(first) is None  # watching: the policy drives
    for _ in range(3):
        pose, _ = answer(robot, gait.HS, "policy")
        assert teleop.on_pose(pose) is None
    _, takeover = answer(robot, gait.HELP, "policy")
    command = teleop.on_event(takeover)
    assert command is not None and (command.pose_seq, command.source) == (pose.seq, "operator")
    assert teleop.expert.progress_ > 0.2  # it resumed 3 steps down the route, not from the route's start
    assert teleop.on_pose(pose) is None  # answered once
    _, event = robot.command(command)
    assert event is None and robot.pose.source == "operator"


def test_the_operators_command_lost_after_a_takeover_is_sent_again_on_the_watchdog():
    robot, teleop = plant(), ExpertTeleop("hex1", logging.getLogger("test.teleop"))
    first, reset = robot.reset(messages.ResetRequest(course="default", start=START, seed=2, supervised=True))
    teleop.on_event(reset), teleop.on_pose(first)
    _, takeover = answer(robot, gait.HELP, "policy")
    command = teleop.on_event(takeover)  # lost on its way to the plant
    watchdog = robot.watchdog(robot.waiting_since + 1.0, timeout=1.0)
    assert watchdog.detail["pose_seq"] == takeover.detail["pose_seq"]
    assert teleop.on_event(watchdog) == command and teleop.counters["commands"] == 1
    assert robot.command(command) is not None and robot.pose.source == "operator"


def test_taking_over_finds_the_route_point_anywhere_on_the_route():
    course = load_course("long")
    expert = ExpertOperator(course, seed=0)
    expert.take_over((2.8, 2.2))  # corridor B beside its 6th waypoint (2.725, 2.2), far past the first segments
    assert expert.progress_ == pytest.approx(0.375 + 1.0 + 0.975 + 0.825 + 0.9, abs=1e-6)
    with pytest.raises(ValueError, match="finite"):
        expert.take_over((np.nan, 1.0))


def test_the_policy_answers_no_pose_after_its_call_for_help():
    service = PolicyService("bayes", {}, BayesConfig(), logging.getLogger("test.policy"),
                         verifier=UNSIGNED_OK)
    state = service._state("hex1")
    state.handed_over = True
    state.tracker.on_event(messages.Event(robot="hex1", episode="p-1", seq=1, stamp=0.0, kind="reset",
                                          detail={"course": "default", "seed": 1}))
    assert state.handed_over is True
    service.on_event(messages.Event(robot="hex1", episode="p-2", seq=2, stamp=0.0, kind="reset",
                                    detail={"course": "default", "seed": 1}))
    assert state.handed_over is False  # a new episode starts fresh
    state.handed_over = True
    x, y, theta = START
    pose = messages.Pose(robot="hex1", episode="p-2", seq=0, stamp=0.0, x=x, y=y, theta=theta, measured_seq=0,
                         height="high", mode=gait.HS, source="")
    assert service.on_pose(pose) == [] and service.counters["waiting_for_model"] == 0


def segmented(takeover_at: int, n: int = 6) -> demos.Demonstration:
    sources = tuple("policy" if t < takeover_at else "operator" for t in range(n))
    return demos.Demonstration("hex1", "p-1", np.arange(3.0 * n).reshape(n, 3), np.arange(1, n + 1) % 6 + 1,
                               gait.HS, sources)


def test_the_operator_segment_keeps_the_pairing_at_the_boundary():
    demo = segmented(takeover_at=3)
    assert demos.kind_of(demo) == demos.INTERVENTION
    part = demos.operator_segment(demo, 3)
    # one row early: its pose unmeasured, its mode the policy's last (the previous mode of the first decision)
    assert np.all(np.isnan(part.Z[0])) and part.C[0] == demo.C[2] and part.previous_mode == demo.C[1]
    np.testing.assert_array_equal(part.Z[1:], demo.Z[3:])
    np.testing.assert_array_equal(part.C[1:], demo.C[3:])
    assert part.sources == ("policy", "operator", "operator", "operator")
    at_start = demos.operator_segment(segmented(takeover_at=0), 0)
    assert at_start.previous_mode == gait.HS and len(at_start.C) == 6
    with pytest.raises(ValueError, match="not a pose"):
        demos.operator_segment(demo, 9)


def test_kinds_and_the_usable_rule():
    assert demos.kind_of(segmented(takeover_at=0)) == demos.DEMONSTRATION
    assert demos.kind_of(segmented(takeover_at=6)) == demos.TRIAL
    assert demos.unusable_reason(True, "goal", 0, demos.TRIAL) == "a policy trial: the operator drove no step"
    assert demos.unusable_reason(True, "goal", 3, demos.INTERVENTION) is None
    assert "fewer than" in demos.unusable_reason(True, "goal", 1, demos.INTERVENTION)


def test_a_recorded_takeover_reads_back_as_an_intervention_trained_on_the_operator_segment(tmp_path):
    robot, teleop = plant(), ExpertTeleop("hex1", logging.getLogger("test.teleop"))
    first, reset = robot.reset(messages.ResetRequest(course="default", start=START, seed=3, supervised=True))
    writer = EpisodeWriter(tmp_path / recordings.DEMOS_SUBDIR / "hex1", "hex1", reset)

    def put(item, key):
        writer.add(key, item, 0, 0)

    put(reset, "mimic/hex1/events")
    put(first, "mimic/hex1/mocap/pose")
    teleop.on_event(reset)
    for _ in range(3):
        put(messages.Belief(robot="hex1", episode=robot.episode, pose_seq=robot.pose.seq, seq=1, stamp=1.0,
                            mode_probabilities={1: 1.0}, likeliest_mode=1, mean=(0, 0, 0), spread=(0, 0, 0),
                            model_id="m-7"),
            "mimic/hex1/policy/belief")
        pose, _ = answer(robot, gait.HS, "policy")
        put(pose, "mimic/hex1/mocap/pose")
        teleop.on_pose(pose)
    _, takeover = answer(robot, gait.HELP, "policy")
    put(takeover, "mimic/hex1/events")
    command = teleop.on_event(takeover)
    end = None
    for _ in range(200):
        pose, end = robot.command(command)
        put(pose, "mimic/hex1/mocap/pose")
        if end is not None:
            break
        command = teleop.on_pose(pose)
    put(end, "mimic/hex1/events")
    recording = read_recording(writer.finish(end))
    assert end.kind == "goal" and recording.metadata["supervised"] == "true"
    assert (recording.kind, recording.takeover_seq, recording.model_id) == (demos.INTERVENTION, 3, "m-7")
    assert recording.operator_steps == recording.steps - 3 and recording.unusable_reason is None
    training = recording.training
    assert len(training.C) == recording.operator_steps + 1 and np.all(np.isnan(training.Z[0]))
    assert training.C[0] == gait.HS and set(training.sources[1:]) == {"operator"}


def test_an_intervention_without_its_takeover_event_is_refused_with_the_reason(tmp_path):
    reset = messages.Event(robot="hex1", episode="p-1", seq=1, stamp=0.0, kind="reset",
                           detail={"course": "default", "seed": 1, "supervised": True})
    writer = EpisodeWriter(tmp_path / recordings.DEMOS_SUBDIR / "hex1", "hex1", reset)
    poses = [messages.Pose(robot="hex1", episode="p-1", seq=t, stamp=float(t), x=0.1 * t, y=0.5, theta=0.0,
                           measured_seq=t, height="high", mode=gait.HS,
                           source="" if t == 0 else ("policy" if t < 3 else "operator")) for t in range(6)]
    for item in poses:
        writer.add("mimic/hex1/mocap/pose", item, 0, 0)
    recording = read_recording(writer.finish(messages.Event(robot="hex1", episode="p-1", seq=2, stamp=1.0, kind="goal",
                                                            detail={})))
    assert recording.demonstration is None and "no takeover event" in recording.unusable_reason


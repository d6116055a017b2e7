"""The plant service without Zenoh: poses without a measurement, late measurements, the conditions in the reset
event and in the recording's metadata, and the plant's condition settings."""

import logging
import time

import pydantic
import pytest

from services import recordings
from services.plant.__main__ import PlantSettings
from services.plant.service import Plant
from services.plant.sim import PlantConditions
from services.recordings import EpisodeWriter, read_recording
from shared import gait, messages
from services.courses import load_course
from shared.course import Course, points_in_polygon

CORRIDOR_A = (0.4, 0.475, 0.0)  # facing the pipe rack (overhead, x from 1.0 to 1.5)
NOISE = (0.002, 0.002, 0.01)


def plant(conditions: PlantConditions = PlantConditions()) -> Plant:
    return Plant("hex1", "default", NOISE, 150, logging.getLogger("test.plant"), conditions)


def command(plant: Plant, mode: int) -> tuple[messages.Pose, messages.Event | None]:
    """Answer the plant's current pose with ``mode``, as an operator does."""
    answer = messages.ModeCommand(robot="hex1", episode=plant.episode, pose_seq=plant.pose.seq, seq=plant.pose.seq + 1,
                                  stamp=time.time(), mode=mode, source="operator")
    result = plant.command(answer)
    assert result is not None
    return result


def test_an_occluded_step_publishes_its_pose_without_a_measurement():
    occluding = plant(PlantConditions(occlude_overhead=True))
    pose, _ = occluding.reset(messages.ResetRequest(course="default", start=CORRIDOR_A, seed=3))
    assert pose.measured and pose.measured_seq == 0 == pose.seq
    rack = occluding.sim.course.overhead[0]
    hidden = []
    for _ in range(12):
        pose, event = command(occluding, gait.LS)
        assert event is None and pose.seq == occluding.sim._steps
        assert (pose.height, pose.mode, pose.source) == ("low", gait.LS, "operator")  # the status is always there
        under = bool(points_in_polygon(occluding.sim.true_pose[:2], rack))
        if under:
            assert (pose.x, pose.y, pose.theta, pose.measured_seq) == (None, None, None, None)
        else:
            assert pose.measured_seq == pose.seq and None not in (pose.x, pose.y, pose.theta)
        assert messages.decode(messages.encode(pose), messages.Pose) == pose
        hidden.append(under)
    assert 3 <= sum(hidden) < len(hidden)


def test_a_late_measurement_names_the_step_it_was_taken_at():
    late = plant(PlantConditions(latency_steps=2))
    late.reset(messages.ResetRequest(course="default", start=CORRIDOR_A, seed=3))
    poses = [command(late, gait.HS)[0] for _ in range(4)]
    assert [(p.seq, p.measured_seq) for p in poses] == [(1, None), (2, None), (3, 1), (4, 2)]
    assert all(messages.decode(messages.encode(p), messages.Pose) == p for p in poses)


def test_the_reset_event_and_the_recording_name_the_conditions(tmp_path):
    conditions = PlantConditions(occlude_overhead=True, dropout=0.2, latency_steps=2, mocap_noise_scale=5,
                                 slip_scale=2.5)
    faulty = plant(conditions)
    pose, reset = faulty.reset(messages.ResetRequest(course="default", seed=4))
    assert {key: value for key, value in reset.detail.items() if key.startswith("condition_")} == {
        "condition_occlude_overhead": True, "condition_dropout": 0.2, "condition_latency_steps": 2,
        "condition_mocap_noise_scale": 5.0, "condition_slip_scale": 2.5,
    }
    assert len(reset.detail) <= messages.MAX_DETAIL_ITEMS
    assert messages.decode(messages.encode(reset), messages.Event) == reset
    assert faulty.sim.conditions == conditions

    writer = EpisodeWriter(tmp_path / recordings.DEMOS_SUBDIR / "hex1", "hex1", reset)
    writer.add("mimic/hex1/events", reset, 0, 0)
    writer.add("mimic/hex1/mocap/pose", pose, 1, 1)
    path = writer.finish(messages.Event(robot="hex1", episode=reset.episode, seq=2, stamp=1.0, kind="help", detail={}))
    metadata = read_recording(path).metadata
    assert {key: metadata[key] for key in metadata if key.startswith("condition_")} == {
        "condition_occlude_overhead": "true", "condition_dropout": "0.2", "condition_latency_steps": "2",
        "condition_mocap_noise_scale": "5.0", "condition_slip_scale": "2.5",
    }
    assert metadata["course"] == "default" and metadata["outcome"] == "help"


def test_a_fault_free_plant_records_its_conditions_too():
    _, reset = plant().reset(messages.ResetRequest(course="default", seed=4))
    assert reset.detail["condition_dropout"] == 0.0 and reset.detail["condition_occlude_overhead"] is False


def test_condition_settings_from_flags_and_environment(monkeypatch):
    flags = ["--occlude-overhead", "--dropout", "0.2", "--latency-steps", "2", "--mocap-noise-scale", "5",
             "--slip-scale", "2.5"]
    assert PlantSettings.from_cli(flags).conditions == PlantConditions(
        occlude_overhead=True, dropout=0.2, latency_steps=2, mocap_noise_scale=5.0, slip_scale=2.5)
    assert PlantSettings.from_cli([]).conditions == PlantConditions()
    monkeypatch.setenv("MIMIC_DROPOUT", "0.1")
    monkeypatch.setenv("MIMIC_OCCLUDE_OVERHEAD", "true")
    assert PlantSettings.from_cli([]).conditions == PlantConditions(occlude_overhead=True, dropout=0.1)
    assert PlantSettings.from_cli(["--dropout", "0.3"]).conditions.dropout == 0.3  # the flag wins


@pytest.mark.parametrize("flags, field", [
    (["--dropout", "1"], "dropout"),
    (["--latency-steps", "51"], "latency_steps"),
    (["--latency-steps", "1.5"], "latency_steps"),
    (["--mocap-noise-scale", "-1"], "mocap_noise_scale"),
    (["--slip-scale", "nan"], "slip_scale"),
])
def test_bad_condition_settings_name_the_field_and_value(flags, field):
    with pytest.raises(pydantic.ValidationError) as error:
        PlantSettings.from_cli(flags)
    assert field in str(error.value) and f"input_value='{flags[1]}'" in str(error.value)


def test_the_watchdog_repeats_while_the_plant_waits_and_counts_one_trip():
    waiting = plant()
    waiting.reset(messages.ResetRequest(course="default", start=CORRIDOR_A, seed=3))
    start = waiting.waiting_since
    assert waiting.watchdog(start + 0.5, timeout=1.0) is None
    first = waiting.watchdog(start + 1.0, timeout=1.0)
    assert first.kind == "watchdog" and first.detail["pose_seq"] == 0 and first.episode == waiting.episode
    assert waiting.watchdog(start + 1.5, timeout=1.0) is None               # once per timeout, not per tick
    again = waiting.watchdog(start + 2.0, timeout=1.0)
    assert again.detail["pose_seq"] == 0 and again.seq > first.seq
    assert waiting.counters["watchdog_trips"] == 1 and waiting.watchdog_tripped
    command(waiting, gait.HS)                                                # the command came: a new wait
    assert not waiting.watchdog_tripped and waiting.watchdog(waiting.waiting_since + 0.9, timeout=1.0) is None
    assert waiting.watchdog(waiting.waiting_since + 1.0, timeout=1.0).detail["pose_seq"] == 1
    assert waiting.counters["watchdog_trips"] == 2


def test_the_plant_answers_the_map_of_its_current_course():
    robot = plant()
    assert robot.course_map().course == "default"  # before any episode: the default course
    robot.reset(messages.ResetRequest(course="long", seed=1))
    answer = messages.decode(messages.encode(robot.course_map()), messages.CourseMap)
    assert answer.robot == "hex1" and answer.course == "long"
    assert Course.from_dict(answer.layout).to_dict() == load_course("long").to_dict()


def test_a_realtime_step_stamps_its_pose_when_the_step_is_over():
    """The pose is measured at the end of the step, published then and re-published with that stamp."""
    import threading

    from services.plant.service import step

    class Publisher:
        def __init__(self):
            self.sent = []

        def put(self, data):
            self.sent.append((time.time(), data))

    robot, poses, events = plant(), Publisher(), Publisher()
    before, _ = robot.reset(messages.ResetRequest(course="default", start=CORRIDOR_A, seed=3))
    factor = 40.0
    answer = messages.ModeCommand(robot="hex1", episode=robot.episode, pose_seq=0, seq=1, stamp=time.time(),
                                  mode=gait.HS, source="operator")
    started = time.time()
    step(robot, answer, poses, events, factor, 0.02, threading.Event())
    sent = [(at, messages.decode(data, messages.Pose)) for at, data in poses.sent]
    assert [pose.seq for _, pose in sent[:-1]] == [0] * (len(sent) - 1) and sent[-1][1].seq == 1
    assert all(pose.stamp == before.stamp for _, pose in sent[:-1])
    sent_at, stepped = sent[-1]
    assert started + robot.sim.gait.step_duration / factor <= stepped.stamp <= sent_at
    assert robot.pose == stepped  # what the plant re-publishes from now on


def test_an_inbox_item_of_an_unknown_tag_is_a_counted_dropped_malformed_message_not_a_reset():
    import threading

    from services.plant.service import handle

    class Publisher:
        def __init__(self):
            self.sent = []

        def put(self, data):
            self.sent.append(data)

    robot, poses, events = plant(), Publisher(), Publisher()
    robot.reset(messages.ResetRequest(course="default", start=CORRIDOR_A, seed=3))
    episode = robot.episode
    for _ in range(3):
        handle(("rest", object()), robot, poses, events, 0.0, 0.05, threading.Event())
    assert robot.rejects.counts == {"inbox tag 'rest'": 3} and robot.stats()["rejected_total"] == 3
    assert robot.episode == episode and robot.counters["resets"] == 1 and poses.sent == events.sent == []
    answer = messages.ModeCommand(robot="hex1", episode=episode, pose_seq=0, seq=1, stamp=time.time(), mode=gait.HS,
                                  source=messages.CommandSource.OPERATOR)

    class Sample:  # what the plant reads of a zenoh.Sample
        key_expr = "mimic/hex1/cmd/mode"
        payload = type("Payload", (), {"to_bytes": lambda self: messages.encode(answer)})()

    handle(("cmd", Sample()), robot, poses, events, 0.0, 0.05, threading.Event())  # a known tag still goes its way
    assert robot.pose.seq == 1 and len(poses.sent) == 1 and robot.rejects.total == 3

"""Demonstration files: pairing commands with the pose they were issued at, truncation, incompleteness."""

import numpy as np
import pytest

from services.logger.recorder import DemoRecorder
from shared import demos
from shared import messages as msg


def pose(seq, x, robot="hex1"):
    """Measurement ``seq``, stamped at time ``seq``."""
    return msg.Pose(robot, seq, float(seq), x, 2 * x, 0.1 * x, "high")


def command(stamp, mode, robot="hex1"):
    """A command issued at time ``stamp``."""
    return msg.ModeCommand(robot, int(stamp * 10), float(stamp), mode, "teleop")


def event(kind, seq=1, **detail):
    return msg.Event("hex1", seq, 0.0, kind, detail)


def write(recorder, items):
    """Add messages to a recorder in order, as the logger would."""
    for t, item in enumerate(items):
        name = type(item).__name__
        key = {"Pose": f"mimic/{item.robot}/mocap/pose", "ModeCommand": f"mimic/{item.robot}/cmd/mode",
               "Event": "mimic/hex1/events"}[name]
        recorder.add(key, name, msg.encode(item), t, t, getattr(item, "source", ""))


def directory(tmp_path):
    return tmp_path / demos.DEMOS_SUBDIR / "hex1"


def record(tmp_path, items, end="goal", chunk_size=4096):
    recorder = DemoRecorder(directory(tmp_path), "hex1", event("reset", course="default", seed=5), chunk_size)
    write(recorder, [event("reset", course="default", seed=5), *items])
    if end is None:
        return recorder
    write(recorder, [event(end, seq=2)])
    recorder.finish(event(end, seq=2))
    return recorder


def test_each_command_is_paired_with_the_last_pose_before_it(tmp_path):
    items = [
        command(0.5, 1),                    # before any pose: dropped
        pose(1, 0.0), pose(1, 0.0),         # a re-published measurement
        command(1.5, 1),
        pose(2, 1.0), command(2.5, 4),
        pose(3, 2.0), pose(4, 3.0), command(4.5, 5),   # the latest pose counts
        pose(5, 4.0), command(5.5, -1),     # HELP: not part of the demonstration
        pose(6, 5.0), command(6.5, 2),      # answers the final pose: drove no step
    ]
    recorder = record(tmp_path, items)
    demo = demos.read_demo(recorder.path)
    np.testing.assert_allclose(demo.Z[:, 0], [0.0, 1.0, 3.0])
    np.testing.assert_allclose(demo.Z[:, 1], [0.0, 2.0, 6.0])
    np.testing.assert_allclose(demo.Z[:, 2], [0.0, 0.1, 0.3])
    np.testing.assert_array_equal(demo.C, [1, 4, 5])
    assert demo.counts == {"Pose": 7, "ModeCommand": 6, "Event": 2}
    assert demo.complete and demo.outcome == "goal" and not demo.truncated
    assert demo.metadata["n_poses"] == "7" and demo.metadata["n_commands"] == "6"
    assert demo.metadata["course"] == "default" and demo.metadata["seed"] == "5"
    assert demo.metadata["operator"] == "teleop"


def test_pairing_is_per_robot(tmp_path):
    items = [pose(1, 1.0), pose(1, 9.0, robot="other"), command(1.5, 2), command(1.5, 3, robot="other"),
             pose(2, 2.0), pose(2, 8.0, robot="other")]
    demo = demos.read_demo(record(tmp_path, items).path)
    np.testing.assert_allclose(demo.Z[:, 0], [1.0, 9.0])
    np.testing.assert_array_equal(demo.C, [2, 3])


def test_pairing_follows_stamps_not_arrival_order(tmp_path):
    # the command answering pose 2 reached the logger before pose 2 itself, and the last one after pose 4
    items = [pose(1, 0.0), command(1.5, 1), command(2.5, 4), pose(2, 1.0), pose(3, 2.0), pose(4, 3.0),
             command(3.5, 5)]
    demo = demos.read_demo(record(tmp_path, items).path)
    np.testing.assert_allclose(demo.Z[:, 0], [0.0, 1.0, 2.0])
    np.testing.assert_array_equal(demo.C, [1, 4, 5])


def test_complete_file_is_renamed_and_listed(tmp_path):
    recorder = record(tmp_path, [pose(1, 0.0), command(1.5, 1)])
    assert recorder.path.name.endswith(".mcap") and not recorder.path.name.endswith(demos.INCOMPLETE_SUFFIX)
    assert [d.path for d in demos.list_demos(tmp_path)] == [recorder.path]


def test_truncated_file_keeps_finished_chunks_and_is_incomplete(tmp_path):
    items = [x for t in range(1, 200) for x in (pose(t, float(t)), command(t + 0.5, 1 + t % 6))]
    recorder = record(tmp_path, items, end=None, chunk_size=512)  # never finished: like a kill -9
    size = recorder.path.stat().st_size
    assert size > 2000  # several chunks already on disk without any flush or close
    data = recorder.path.read_bytes()
    cut = tmp_path / "cut.incomplete.mcap"
    cut.write_bytes(data[: size - 100])  # and a torn last record
    for path in (recorder.path, cut):
        demo = demos.read_demo(path)
        assert demo.truncated and not demo.complete
        assert 20 < len(demo.C) < 199
        np.testing.assert_allclose(demo.Z[:, 0], np.arange(1, len(demo.C) + 1))
    assert demos.list_demos(tmp_path) == []
    assert len(demos.list_demos(tmp_path, include_incomplete=True)) == 1


def test_abandoned_demo_stays_incomplete(tmp_path):
    recorder = record(tmp_path, [pose(1, 0.0), command(1.5, 1)], end=None)
    path = recorder.abandon("reset")
    demo = demos.read_demo(path)
    assert path.name.endswith(demos.INCOMPLETE_SUFFIX)
    assert not demo.truncated and not demo.complete
    assert demo.outcome == "incomplete:reset"
    assert demos.training_set(tmp_path) == []


def test_training_set_keeps_successful_demos_with_enough_steps(tmp_path):
    record(tmp_path, [pose(1, 0.0), command(1.5, 1), pose(2, 1.0), command(2.5, 1), pose(3, 2.0)])
    record(tmp_path, [pose(1, 0.0), command(1.5, 1), pose(2, 1.0), command(2.5, 2), pose(3, 2.0)], end="collision")
    record(tmp_path, [pose(1, 0.0), command(1.5, 1), pose(2, 1.0)])
    pairs = demos.training_set(tmp_path)
    assert len(pairs) == 1
    Z, C = pairs[0]
    assert Z.shape == (2, 3) and C.tolist() == [1, 1]
    assert len(demos.training_set(tmp_path, outcomes=("goal", "collision"))) == 2


def test_invalid_recorded_message_is_reported(tmp_path):
    recorder = DemoRecorder(directory(tmp_path), "hex1", event("reset"), 4096)
    recorder.add("mimic/hex1/mocap/pose", "Pose", b"\xc1garbage", 0, 0)
    recorder.finish(event("goal"))
    with pytest.raises(ValueError, match="recorded message is invalid"):
        demos.read_demo(recorder.path)


def test_missing_directory_lists_nothing(tmp_path):
    assert demos.list_demos(tmp_path / "nowhere") == []


def test_logger_keeps_stragglers_stamped_before_the_outcome(tmp_path):
    import logging

    from services.logger.service import DemoLogger

    logger = DemoLogger("hex1", tmp_path, 4096, logging.getLogger("test"), linger=60.0)
    feed = [
        ("event", "mimic/hex1/events", msg.Event("hex1", 1, 0.5, "reset", {"course": "default"})),
        ("pose", "mimic/hex1/mocap/pose", pose(1, 0.0)),
        ("cmd", "mimic/hex1/cmd/mode", command(1.5, 1)),
        ("pose", "mimic/hex1/mocap/pose", pose(2, 1.0)),
        ("event", "mimic/hex1/events", msg.Event("hex1", 2, 3.0, "goal", {})),
        ("cmd", "mimic/hex1/cmd/mode", command(2.5, 4)),   # overtaken by the goal event: still part of it
        ("pose", "mimic/hex1/mocap/pose", pose(4, 2.0)),    # measured after the outcome: not part of it
        ("cmd", "mimic/hex1/cmd/mode", msg.ModeCommand("other", 1, 2.0, 1, "teleop")),  # wrong robot: rejected
    ]
    for tag, key, message in feed:
        logger.handle(tag, key, msg.encode(message), 0)
    logger.tick()
    assert logger.finished == []  # still lingering
    logger.tick(force=True)
    [demo] = demos.list_demos(tmp_path)
    assert demo.counts == {"Pose": 2, "ModeCommand": 2, "Event": 2}
    np.testing.assert_array_equal(demo.C, [1])  # the 2nd command answered the final pose
    assert logger.received["outside_demo"] == 1 and logger.rejects.total == 1


def test_a_file_renamed_while_listing_is_skipped(tmp_path, monkeypatch):
    import shared.demos as demos

    monkeypatch.setattr(demos, "demo_files", lambda data_dir, robot=None: [tmp_path / "gone.incomplete.mcap"])
    assert demos.list_demos(tmp_path, include_incomplete=True) == []

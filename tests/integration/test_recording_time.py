"""Time in a recording: a policy's trial on a real-time plant has one pose message per step, each stamped when
its step ended (not when its command started it) and logged no earlier than its stamp."""

from __future__ import annotations

import pytest
from mcap.reader import make_reader

from services.clients.bus import run_episode, serve_bundle
from services.recordings import list_recordings
from shared import gait, keys, messages

from .conftest import ROBOT, stats, wait_for

pytestmark = pytest.mark.slow  # a realtime closed-loop trial recorded

REALTIME_FACTOR = 20.0


def test_a_realtime_trial_records_one_pose_per_step_stamped_when_measured(stack, bus):
    from services.courses import load_course
    from services.experiment import offline

    course = load_course("default")
    policies = offline.train(offline.expert_demonstrations(course, n=3, seed=0).pairs)
    stack.start(["plant", "logger", "policy"],
                args={"plant": ["--realtime-factor", str(REALTIME_FACTOR), "--watchdog-seconds", "30"]})
    stack.wait_alive(timeout=60)
    with serve_bundle(bus, "m-test", policies.bundle.to_bytes()):
        wait_for(lambda: stats(bus, "policy")["model_id"] == "m-test", 30, "the policy to load the test's model")
    start = offline.trial_starts(course, 1, seed=0)[0]
    episode = run_episode(bus, ROBOT, "default", start=start, seed=11, timeout=120.0)
    steps = max(pose.seq for pose in episode.poses)  # the steps taken (the last one may be a call for help)
    assert steps >= 3
    logger = wait_for(lambda: (s := stats(bus, "logger"))["finished"] == 1 and s, 30, "the logger to finish the file")
    # the plant re-published its poses at 20 Hz during the steps: seen, counted, not written
    assert logger["received"]["pose_repeats"] > steps

    [recording] = list_recordings(stack.data_dir)
    assert recording.complete and recording.kind == "trial"
    poses, log_times, commands = [], [], {}
    with open(recording.path, "rb") as stream:
        for _, channel, message in make_reader(stream).iter_messages():
            if channel.topic == keys.pose_key(ROBOT):
                poses.append(messages.from_json(message.data, messages.Pose))
                log_times.append(message.log_time)
                assert message.publish_time == int(poses[-1].stamp * 1e9)
            elif channel.topic == keys.cmd_key(ROBOT):
                command = messages.from_json(message.data, messages.ModeCommand)
                commands[command.pose_seq] = command
    assert [pose.seq for pose in poses] == list(range(steps + 1))  # exactly one pose message per step
    assert recording.metadata["n_poses"] == str(steps + 1) and int(recording.metadata["n_pose_repeats"]) > steps
    assert all(int(pose.stamp * 1e9) <= log_time for pose, log_time in zip(poses, log_times))
    assert log_times == sorted(log_times)
    # each step's pose is measured at its end: at least a step's duration after the command that started it
    duration = gait.GaitParams().step_duration / REALTIME_FACTOR
    late = [(pose.seq, round(pose.stamp - commands[pose.seq - 1].stamp, 3)) for pose in poses[1:]
            if pose.stamp - commands[pose.seq - 1].stamp < 0.9 * duration]
    assert not late, f"poses stamped before their step of {duration} s was over: {late}"

"""The plant process started with a sensing fault: under the pipe rack its poses carry no measurement, and the
reset event and the logger's recording name the conditions."""

import time

import pytest
import zenoh

from services.recordings import list_recordings
from shared import gait, keys, messages

from .conftest import ROBOT, events, next_event, wait_for

pytestmark = pytest.mark.slow  # a plant with occlusion driven through the pipe rack over the bus

CORRIDOR_A = (0.4, 0.475, 0.0)  # facing the pipe rack (overhead, x from 1.0 to 1.5), the wall at x = 2.6 behind it
RACK_X = (1.0, 1.5)
#: low-gait steps that take the robot from CORRIDOR_A past the rack (0.094 m each) and stop well before the wall
STEPS = 16


def test_occlude_overhead_publishes_poses_without_measurement_under_the_rack(stack, bus):
    stack.start(["plant", "logger"], args={"plant": ["--occlude-overhead"]})
    stack.wait_alive(timeout=30)
    poses = bus.declare_subscriber(keys.pose_key(ROBOT), zenoh.handlers.FifoChannel(4096))
    event_sub = events(bus)

    request = messages.encode(messages.ResetRequest(course="default", start=CORRIDOR_A, seed=2))
    [reply] = list(bus.get(keys.reset_key(ROBOT), payload=request, timeout=10.0))
    current = messages.decode(reply.ok.payload.to_bytes(), messages.ResetReply).pose
    assert current.measured_seq == 0 and current.x is not None
    reset = next_event(event_sub, {"reset"}, 5)
    assert reset.detail["condition_occlude_overhead"] is True and reset.detail["condition_dropout"] == 0.0

    def next_pose(after: int) -> messages.Pose:
        def newer():
            while (sample := poses.try_recv()) is not None:
                pose = messages.decode(sample.payload.to_bytes(), messages.Pose)
                if pose.episode == current.episode and pose.seq > after:
                    return pose
            return None
        return wait_for(newer, 5, f"the pose after seq {after}")

    def answer(mode: int) -> messages.Pose:
        command = messages.ModeCommand(robot=ROBOT, episode=current.episode, pose_seq=current.seq, seq=current.seq + 1,
                                       stamp=time.time(), mode=mode, source="operator")
        bus.put(keys.cmd_key(ROBOT), messages.encode(command), encoding=messages.encoding_of(messages.ModeCommand))
        return next_pose(current.seq)

    stepped = []
    for seq in range(1, STEPS + 1):  # the low gait walks under the rack
        current = answer(gait.LS)
        stepped.append(current)
        assert current.seq == seq and (current.height, current.mode, current.source) == ("low", gait.LS, "operator")
    current = answer(gait.HELP)  # ends the episode, so the logger closes its file
    assert next_event(event_sub, {"help", "collision", "goal", "timeout"}, 5).kind == "help"
    missing = [pose for pose in stepped if not pose.measured]
    assert 3 <= len(missing) < len(stepped)
    assert all((p.x, p.y, p.theta, p.measured_seq) == (None, None, None, None) for p in missing)
    measured = [pose for pose in stepped if pose.measured]
    assert all(p.measured_seq == p.seq for p in measured)
    # the gap in the measurements is where the rack is: the last pose before it and the first after it
    before = max((p for p in measured if p.seq < missing[0].seq), key=lambda p: p.seq)
    after = min((p for p in measured if p.seq > missing[-1].seq), key=lambda p: p.seq)
    assert before.x < RACK_X[0] < RACK_X[1] < after.x

    recorded = wait_for(lambda: [r for r in list_recordings(stack.data_dir) if r.complete], 10, "the recording")
    assert recorded[0].metadata["condition_occlude_overhead"] == "true"
    assert recorded[0].metadata["condition_latency_steps"] == "0"

"""Messages cross real processes: reset queryable, pose and mode traffic, liveliness."""

import signal
import time

import pytest
import zenoh

from services.clients import bus as bus_client
from shared import keys, messages

from .conftest import ROBOT, alive, reset, stats, wait_for


def test_reset_pose_and_mode_cross_processes(stack, bus):
    stack.start(["plant"], args={"plant": ["--pose-rate-hz", "20"]})
    stack.wait_alive(timeout=30)
    poses = bus.declare_subscriber(keys.pose_key(ROBOT), zenoh.handlers.FifoChannel(1024))

    reply = reset(bus, seed=3)
    assert reply.course == "default" and reply.seed == 3 and reply.pose.robot == ROBOT
    assert 0.0 < reply.pose.x < 1.0 and reply.pose.height == "high"

    def received():
        sample = poses.try_recv()
        return None if sample is None else messages.decode(sample.payload.to_bytes(), messages.Pose)

    first = wait_for(received, 5, "the first pose")
    assert first.seq == reply.pose.seq and first.x == reply.pose.x
    # the measurement is re-published at the fixed rate, unchanged
    start = time.monotonic()
    repeats = [wait_for(received, 2, "a re-published pose") for _ in range(6)]
    elapsed = time.monotonic() - start
    assert all(p.seq == reply.pose.seq for p in repeats)
    assert 0.15 < elapsed < 1.5  # 6 poses at 20 Hz is about 0.3 s

    episode = reply.pose.episode
    assert reply.pose.seq == 0 and reply.pose.mode == 1 and reply.pose.source == ""

    def command(episode, pose_seq, mode=1):
        return messages.ModeCommand(robot=ROBOT, episode=episode, pose_seq=pose_seq, seq=1, stamp=time.time(),
                                    mode=mode, source="operator")

    for message in (command("other-1", 0, 3),   # another episode (e.g. the previous one's last answer)
                    command(episode, 5, 3),     # a pose this episode never had
                    command(episode, 0),        # the answer to the current pose: executed
                    command(episode, 0, 3)):    # a second answer to the same pose
        bus.put(keys.cmd_key(ROBOT), messages.encode(message), encoding=messages.encoding_of(messages.ModeCommand))
    stepped = wait_for(lambda: (p := received()) is not None and p.seq > reply.pose.seq and p, 5, "the post-step pose")
    assert stepped.seq == 1 and stepped.episode == episode and stepped.mode == 1 and stepped.source == "operator"
    assert 0.05 < stepped.x - reply.pose.x < 0.2  # one straight step is about 0.11 m
    counters = wait_for(lambda: (c := stats(bus, "plant")["counters"]).get("commands") == 4 and c, 5, "4 commands")
    assert counters["steps"] == 1 and counters["resets"] == 1
    assert counters["ignored_other_episode"] == 1 and counters["ignored_not_current_pose"] == 2


def test_reset_with_bad_request_replies_with_an_error(stack, bus):
    stack.start(["plant"])
    stack.wait_alive(timeout=30)
    bad_course = messages.encode(messages.ResetRequest(course="nowhere"))
    replies = list(bus.get(keys.reset_key(ROBOT), payload=bad_course, timeout=5.0))
    assert len(replies) == 1 and replies[0].err is not None
    assert "unknown course 'nowhere'" in replies[0].err.payload.to_bytes().decode()
    replies = list(bus.get(keys.reset_key(ROBOT), payload=b"\x00garbage", timeout=5.0))
    assert replies[0].err is not None and "msgpack" in replies[0].err.payload.to_bytes().decode()
    assert stats(bus, "plant")["rejected_total"] == 2


def test_a_reset_nobody_answers_is_an_episode_lost_to_wait_out_and_a_refusal_is_not(stack, bus):
    stack.start(["plant"])
    stack.wait_alive(timeout=30)
    with pytest.raises(bus_client.EpisodeLost, match="plant of nobody did not answer the reset") as lost:
        bus_client.reset(bus, "nobody", "default", timeout=0.5)  # no plant: wait for one, then ask again
    assert lost.value.service == "plant" and lost.value.episode == ""
    with pytest.raises(RuntimeError, match="unknown course 'nowhere'") as refused:
        bus_client.reset(bus, ROBOT, "nowhere")
    assert not isinstance(refused.value, bus_client.EpisodeLost)  # asking again changes nothing


def test_liveliness_appears_and_disappears(stack, bus):
    tokens = bus.liveliness().declare_subscriber(keys.alive_key(ROBOT, "*"), zenoh.handlers.FifoChannel(64))
    stack.start(["plant", "teleop"])
    stack.wait_alive(timeout=30)
    # the test's session learns of the new tokens a moment after the supervisor's session did
    wait_for(lambda: alive(bus) == {"router", "plant", "teleop"}, 5, "plant and teleop tokens")

    stack.children["teleop"].send_signal(signal.SIGINT)  # clean exit undeclares the token
    stack.children["plant"].kill()                       # kill -9: the router drops the token with the link
    assert stack.children["teleop"].wait(10) == 0
    wait_for(lambda: alive(bus) == {"router"}, 10, "plant and teleop tokens to disappear")
    seen = []
    while (sample := tokens.try_recv()) is not None:
        seen.append((keys.service_of_alive(str(sample.key_expr)), sample.kind))
    for service in ("plant", "teleop"):
        assert (service, zenoh.SampleKind.PUT) in seen and (service, zenoh.SampleKind.DELETE) in seen


def test_reset_start_pose_is_used_and_checked(stack, bus):
    stack.start(["plant"])
    stack.wait_alive(timeout=30)
    start = messages.encode(messages.ResetRequest(course="default", start=(0.4, 0.5, 0.25), seed=1))
    [reply] = list(bus.get(keys.reset_key(ROBOT), payload=start, timeout=5.0))
    pose = messages.decode(reply.ok.payload.to_bytes(), messages.ResetReply).pose
    assert abs(pose.x - 0.4) < 0.02 and abs(pose.y - 0.5) < 0.02 and abs(pose.theta - 0.25) < 0.05
    outside = messages.encode(messages.ResetRequest(course="default", start=(1e300, 1e300, 0.0)))
    [reply] = list(bus.get(keys.reset_key(ROBOT), payload=outside, timeout=5.0))
    assert reply.err is not None and "outside course 'default' bounds" in reply.err.payload.to_bytes().decode()
    assert stack.children["plant"].poll() is None

"""Hostile input: 10 000 malformed payloads on every key the services listen to. Nobody dies, every payload
is counted as rejected by every service that receives it, and valid traffic still flows afterwards."""

import math
import random
import time

import msgpack
import pytest
import zenoh

from services.recordings import list_recordings
from shared import keys, messages

from .conftest import ROBOT, events, next_event, reset, stats, wait_for

pytestmark = pytest.mark.slow  # a flood of malformed payloads at every service of a running stack

N_PAYLOADS = 10_000
N_RESET_QUERIES = 300

VALID = {
    "pose": messages.Pose(robot=ROBOT, episode="p1-1", seq=1, stamp=1.0, x=0.5, y=0.5, theta=0.0, measured_seq=1,
                          height="high", mode=1, source="operator"),
    "cmd": messages.ModeCommand(robot=ROBOT, episode="p1-1", pose_seq=1, seq=1, stamp=1.0, mode=1, source="operator"),
    "event": messages.Event(robot=ROBOT, episode="p1-1", seq=1, stamp=1.0, kind="goal", detail={}),
    "reset": messages.ResetRequest(course="default"),
}
# per message kind: field -> a value that breaks it
BREAKERS = {
    "pose": {"x": math.nan, "y": math.inf, "theta": "0", "seq": -5, "height": 0.3, "robot": "other", "stamp": None,
             "episode": "a/b", "mode": 0},
    "cmd": {"mode": 9, "mode ": 1, "source": "x", "seq": 1.5, "robot": "a*b", "stamp": math.nan, "pose_seq": -1,
            "episode": None},
    "event": {"kind": "meteor", "detail": [1, 2], "seq": -1, "robot": "other", "stamp": -3.0, "episode": ""},
    "reset": {"course": 7, "start": [1.0, math.nan, 0.0], "seed": -2},
}


TYPES = {"pose": messages.Pose, "cmd": messages.ModeCommand, "event": messages.Event, "reset": messages.ResetRequest}


def hostile_payload(rng: random.Random, kind: str) -> bytes:
    """One seeded malformed payload for a message ``kind`` (a message for another robot on this robot's key
    counts as malformed); a draw that happens to be valid is drawn again."""
    while True:
        payload = _draw(rng, kind)
        try:
            message = messages.decode(payload, TYPES[kind])
        except messages.MessageError:
            return payload
        if getattr(message, "robot", ROBOT) != ROBOT:
            return payload


def _draw(rng: random.Random, kind: str) -> bytes:
    choice = rng.randrange(8)
    wire = msgpack.unpackb(messages.encode(VALID[kind]), strict_map_key=False)
    if choice == 0:
        return rng.randbytes(rng.randrange(0, 200))
    if choice == 1:
        shape = rng.choice([[1, 2, 3], 42, "pose", None, {"a": {"b": [1]}}, [wire], 1.5, True])
        return msgpack.packb(shape)
    if choice == 2:
        field, value = rng.choice(sorted(BREAKERS[kind].items()))
        return msgpack.packb(wire | {field: value})
    if choice == 3:
        others = [name for name in ("Pose", "Event", "ModeCommand", "Nope", None) if name != TYPES[kind].__name__]
        return msgpack.packb(wire | {"_schema": rng.choice(others)})
    if choice == 4:
        return msgpack.packb(wire | {"_v": rng.choice([0, 1, 3, "2", None])})
    if choice == 5:
        if rng.random() < 0.05:  # a few huge arrays: over the size cap
            return msgpack.packb([rng.random() for _ in range(10_000)])
        return msgpack.packb(wire | {"extra": list(range(rng.randrange(1, 50)))})
    if choice == 6:
        truncated = messages.encode(VALID[kind])
        return truncated[: rng.randrange(0, len(truncated))]
    del wire[rng.choice(sorted(wire))]
    return msgpack.packb(wire)


def test_flood_of_malformed_payloads(stack, bus):
    stack.start(["plant", "logger", "teleop"], args={"plant": ["--watchdog-seconds", "30"]})
    stack.wait_alive(timeout=30)
    rng = random.Random(1234)
    publishers = {
        kind: bus.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
        for kind, key in (("pose", keys.pose_key(ROBOT)), ("cmd", keys.cmd_key(ROBOT)),
                          ("event", keys.events_key(ROBOT)))
    }
    sent = {"pose": 0, "cmd": 0, "event": 0, "reset": 0}
    for i in range(N_PAYLOADS - N_RESET_QUERIES):
        kind = ("pose", "cmd", "event")[i % 3]
        publishers[kind].put(hostile_payload(rng, kind))
        sent[kind] += 1
    errors = 0
    for _ in range(N_RESET_QUERIES):
        replies = list(bus.get(keys.reset_key(ROBOT), payload=hostile_payload(rng, "reset"), timeout=5.0))
        errors += sum(reply.err is not None for reply in replies)
        sent["reset"] += 1
    assert sum(sent.values()) == N_PAYLOADS
    assert errors == N_RESET_QUERIES  # every bad reset is answered with an error

    expected = {
        "plant": sent["cmd"] + sent["reset"],
        "teleop": sent["pose"] + sent["event"],
        "logger": sent["pose"] + sent["cmd"] + sent["event"],
    }
    for service, count in expected.items():
        deadline = time.monotonic() + 30
        while (report := stats(bus, service))["rejected_total"] < count and time.monotonic() < deadline:
            time.sleep(0.1)
        assert report["rejected_total"] == count, report
        assert report["inbox_dropped"] == 0, report
    assert all(child.poll() is None for child in stack.children.values())
    assert stats(bus, "plant")["counters"].get("steps", 0) == 0  # nothing hostile moved the robot

    # valid traffic still flows: a full expert demonstration is driven and recorded
    subscriber = events(bus)
    reply = reset(bus, seed=4)
    assert reply.pose.robot == ROBOT
    end = next_event(subscriber, messages.TERMINAL_EVENT_KINDS, timeout=30)
    assert end.detail["steps"] > 20
    recorded = wait_for(lambda: [r for r in list_recordings(stack.data_dir) if r.complete], 10, "the demonstration file")
    assert len(recorded) == 1 and recorded[0].outcome == end.kind
    assert recorded[0].steps == end.detail["steps"] - (end.kind == "help")

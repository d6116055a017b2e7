"""The Foxglove bridge without Zenoh: bus samples in, the foxglove-sdk's WebSocket server out (on a free port),
read by a client speaking Foxglove's protocol."""

from __future__ import annotations

import asyncio
import json
import logging
import struct
import time

import foxglove as sdk
import websockets

from services import foxglove
from services.foxglove_bridge.service import FoxgloveBridge, start_server
from shared import messages

EPISODE = "a1b2c3d4-1"
POSE = messages.Pose(robot="hex1", episode=EPISODE, seq=0, stamp=1.0, x=0.4, y=0.5, theta=0.0, measured_seq=0,
                     height="high", mode=1, source="")
UNMEASURED = messages.Pose(robot="hex1", episode=EPISODE, seq=1, stamp=2.0, x=None, y=None, theta=None,
                           measured_seq=None, height="high", mode=1, source="operator")
RESET = messages.Event(robot="hex1", episode=EPISODE, seq=1, stamp=0.5, kind="reset",
                       detail={"course": "default", "seed": None})


def _serve(robots=()):
    bridge = FoxgloveBridge(sdk.Context(), logging.getLogger("test.bridge"), robots)
    return bridge, start_server(bridge, "127.0.0.1", 0)


async def _advertised(ws, count: int) -> dict:
    channels = {}
    while len(channels) < count:
        op = json.loads(await asyncio.wait_for(ws.recv(), 5))
        if op["op"] == "advertise":
            channels |= {channel["topic"]: channel for channel in op["channels"]}
    return channels


async def _subscribe(ws, channels: dict) -> None:
    await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
        {"id": channel["id"], "channelId": channel["id"]} for channel in channels.values()]}))


async def _received(ws, channels: dict, topics: set[str]) -> dict[str, list[bytes]]:
    """Messages per topic until each of ``topics`` has one; a status message (an error) fails."""
    by_id = {channel["id"]: topic for topic, channel in channels.items()}
    received: dict[str, list[bytes]] = {}
    while not topics <= received.keys():
        frame = await asyncio.wait_for(ws.recv(), 5)
        if isinstance(frame, bytes):
            opcode, subscription, _ = struct.unpack_from("<BIQ", frame)
            received.setdefault(by_id[subscription], []).append(frame[13:])
        else:
            assert json.loads(frame)["op"] != "status", frame
    return received


def test_bus_samples_reach_a_client_on_the_recordings_channels_and_bad_ones_are_counted():
    bridge, server = _serve()

    async def client():
        async with websockets.connect(f"ws://127.0.0.1:{server.port}", subprotocols=["foxglove.sdk.v1"],
                                      max_size=None) as ws:
            assert json.loads(await ws.recv())["op"] == "serverInfo"
            bridge.handle("event", "mimic/hex1/events", messages.encode(RESET), time.time_ns())
            bridge.handle("pose", "mimic/hex1/mocap/pose", messages.encode(POSE), time.time_ns())
            bridge.handle("pose", "mimic/hex2/mocap/pose", messages.encode(POSE), time.time_ns())  # not its key
            bridge.handle("pose", "mimic/hex1/mocap/pose", b"\xc1junk", time.time_ns())
            channels = await _advertised(ws, 6)  # events, course, pose, tf, pose view, body
            # channels made while a client is connected: the SDK registers one for the client just after it sent
            # the advertisement (services/foxglove_bridge/service.py)
            await asyncio.sleep(0.2)
            await _subscribe(ws, channels)
            await asyncio.sleep(0.2)  # the subscriptions are in place
            bridge.handle("pose", "mimic/hex1/mocap/pose", messages.encode(UNMEASURED), time.time_ns())
            return channels, await _received(ws, channels, {"mimic/hex1/mocap/pose", foxglove.topic("hex1", "course")})

    try:
        channels, received = asyncio.run(client())
    finally:
        server.stop()
    schemas = foxglove.channel_schemas()
    assert set(channels) == {"mimic/hex1/events", "mimic/hex1/mocap/pose",
                             *(foxglove.topic("hex1", name) for name in ("course", "tf", "pose", "body"))}
    for channel in channels.values():
        assert json.loads(channel["schema"]) == schemas[channel["schemaName"]] and channel["encoding"] == "json"
    assert messages.from_json(received["mimic/hex1/mocap/pose"][0], messages.Pose) == UNMEASURED
    # the course was sent once, before the subscription: latched, the subscription got it
    assert json.loads(received[foxglove.topic("hex1", "course")][0])["entities"][0]["id"] == "walls"
    assert bridge.received == {"event": 1, "pose": 2} and bridge.rejects.total == 2


def test_a_client_joining_later_gets_every_declared_channel_and_the_course_of_an_episode_it_asked_for():
    bridge, server = _serve(robots=["hex1"])
    now = time.time_ns()
    # a bridge started mid-episode: the first pose names an episode whose reset it never saw, so it asks (once)
    assert bridge.handle("pose", "mimic/hex1/mocap/pose", messages.encode(POSE), now) == "hex1"
    assert bridge.handle("pose", "mimic/hex1/mocap/pose", messages.encode(UNMEASURED), now) is None
    bridge.handle_episode("mimic/hex1/plant/episode", messages.encode(RESET), now)  # the plant's answer
    bridge.handle_episode("mimic/hex1/plant/episode", b"\xc1junk", now)
    bridge.handle_episode("mimic/hex2/plant/episode", messages.encode(RESET), now)  # not the key's robot

    async def client():
        async with websockets.connect(f"ws://127.0.0.1:{server.port}", subprotocols=["foxglove.sdk.v1"],
                                      max_size=None) as ws:
            assert json.loads(await ws.recv())["op"] == "serverInfo"
            channels = await _advertised(ws, len(foxglove.robot_channels("hex1")))
            await _subscribe(ws, channels)  # at once: channels advertised on connection are registered already
            received = await _received(ws, channels, {foxglove.topic("hex1", "course")})
            bridge.handle("pose", "mimic/hex1/mocap/pose", messages.encode(POSE), time.time_ns())
            received |= await _received(ws, channels, {"mimic/hex1/mocap/pose", foxglove.topic("hex1", "tf")})
            return channels, received

    try:
        channels, received = asyncio.run(client())
    finally:
        server.stop()
    assert {topic: channel["schemaName"] for topic, channel in channels.items()} == foxglove.robot_channels("hex1")
    [scene] = received[foxglove.topic("hex1", "course")]
    assert {entity["id"] for entity in json.loads(scene)["entities"]} >= {"walls", "goal", "start"}
    assert messages.from_json(received["mimic/hex1/mocap/pose"][0], messages.Pose) == POSE
    assert bridge.received == {"pose": 3, "episode": 1} and bridge.rejects.total == 2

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
from services.foxglove_bridge.service import FoxgloveBridge
from shared import messages

EPISODE = "a1b2c3d4-1"
POSE = messages.Pose(robot="hex1", episode=EPISODE, seq=0, stamp=1.0, x=0.4, y=0.5, theta=0.0, measured_seq=0,
                     height="high", mode=1, source="")
UNMEASURED = messages.Pose(robot="hex1", episode=EPISODE, seq=1, stamp=2.0, x=None, y=None, theta=None,
                           measured_seq=None, height="high", mode=1, source="operator")
RESET = messages.Event(robot="hex1", episode=EPISODE, seq=1, stamp=0.5, kind="reset",
                       detail={"course": "default", "seed": None})


def test_bus_samples_reach_a_client_on_the_recordings_channels_and_bad_ones_are_counted():
    context = sdk.Context()
    bridge = FoxgloveBridge(context, logging.getLogger("test.bridge"))
    server = sdk.start_server(name="test", host="127.0.0.1", port=0, context=context)

    async def client():
        async with websockets.connect(f"ws://127.0.0.1:{server.port}", subprotocols=["foxglove.sdk.v1"],
                                      max_size=None) as ws:
            assert json.loads(await ws.recv())["op"] == "serverInfo"
            bridge.handle("event", "mimic/hex1/events", messages.encode(RESET), time.time_ns())
            bridge.handle("pose", "mimic/hex1/mocap/pose", messages.encode(POSE), time.time_ns())
            bridge.handle("pose", "mimic/hex2/mocap/pose", messages.encode(POSE), time.time_ns())  # not its key
            bridge.handle("pose", "mimic/hex1/mocap/pose", b"\xc1junk", time.time_ns())
            channels = {}
            while len(channels) < 6:  # events, course, pose, tf, pose view, body
                op = json.loads(await asyncio.wait_for(ws.recv(), 5))
                if op["op"] == "advertise":
                    channels |= {channel["topic"]: channel for channel in op["channels"]}
            await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                {"id": channel["id"], "channelId": channel["id"]} for channel in channels.values()]}))
            await asyncio.sleep(0.2)  # the subscriptions are in place
            bridge.handle("pose", "mimic/hex1/mocap/pose", messages.encode(UNMEASURED), time.time_ns())
            bridge.resend_courses(time.time_ns())
            by_id = {channel["id"]: topic for topic, channel in channels.items()}
            received = {}
            while len(received) < 2:
                frame = await asyncio.wait_for(ws.recv(), 5)
                if isinstance(frame, bytes):
                    opcode, subscription, _ = struct.unpack_from("<BIQ", frame)
                    received[by_id[subscription]] = frame[13:]
            return channels, received

    try:
        channels, received = asyncio.run(client())
    finally:
        server.stop()
    schemas = foxglove.channel_schemas()
    assert set(channels) == {"mimic/hex1/events", "mimic/hex1/mocap/pose",
                             *(foxglove.topic("hex1", name) for name in ("course", "tf", "pose", "body"))}
    for channel in channels.values():
        assert json.loads(channel["schema"]) == schemas[channel["schemaName"]] and channel["encoding"] == "json"
    assert messages.from_json(received["mimic/hex1/mocap/pose"], messages.Pose) == UNMEASURED
    assert json.loads(received[foxglove.topic("hex1", "course")])["entities"][0]["id"] == "walls"
    assert bridge.received == {"event": 1, "pose": 2} and bridge.rejects.total == 2

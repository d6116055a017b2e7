"""The bus live in Foxglove: ``python -m services.foxglove_bridge`` on a secured bus (logged in as the read-only
``view`` role), and a client speaking Foxglove's WebSocket protocol that subscribes to what the server advertises
and decodes live poses, commands, beliefs and their Foxglove views; the same server started by ``mimic up`` (with
a policy imitating on its plant, and a ``mimic view`` started later that draws the episode from its first step) and
by ``mimic view`` beside its page. A client that gets a status message (such as "Unknown channel ID": a
subscription the server dropped) fails."""

from __future__ import annotations

import asyncio
import json
import os
import struct
import subprocess
import sys
import time

import httpx
import pytest

import websockets
import zenoh

from services import foxglove
from services.clients.bus import reset, serve_bundle
from services.courses import load_course
from services.experiment import offline
from services.experiment.runner import stack_robots
from services.foxglove_bridge.__main__ import bus_auth
from services.launcher import Supervisor, interrupt
from services.security.local import LocalSecrets
from services.zenoh_util import client_config, query_json
from shared import keys, messages

from .conftest import ROBOT, Streamed, free_port, wait_for

#: the subprotocol of the foxglove-sdk 0.30 server (the Foxglove WebSocket protocol; it refuses a client that
#: offers only the older name ``foxglove.websocket.v1``)
SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
BUS_TOPICS = {keys.pose_key(ROBOT): messages.Pose, keys.cmd_key(ROBOT): messages.ModeCommand,
              keys.belief_key(ROBOT): messages.Belief, keys.events_key(ROBOT): messages.Event}
VIEW_TOPICS = {foxglove.topic(ROBOT, name) for name in ("course", "tf", "body", "particles")}


async def _connect(port: int, timeout: float):
    deadline = time.monotonic() + timeout
    while True:
        try:
            return await websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=SUBPROTOCOLS, max_size=None)
        except OSError:
            if time.monotonic() > deadline:
                raise
            await asyncio.sleep(0.2)


def _imitated(seen: dict[str, int]) -> bool:
    """Poses, commands and beliefs, three each, and every view have arrived."""
    return min(seen[keys.pose_key(ROBOT)], seen[keys.cmd_key(ROBOT)],
               seen[keys.belief_key(ROBOT)]) >= 3 and all(seen[topic] for topic in VIEW_TOPICS)


async def _watch(port: int, start_episode, timeout: float = 60.0, enough=_imitated) -> tuple[dict, dict, dict]:
    """Subscribe to every bus and view topic the server advertises; (server info, advertised channels by topic,
    payloads received by topic) once ``enough`` says so of the messages per topic."""
    ws = await _connect(port, 30.0)
    async with ws:
        info = json.loads(await asyncio.wait_for(ws.recv(), 10))
        start_episode()
        advertised, received = {}, {}
        deadline = time.monotonic() + timeout

        def counts() -> dict[str, int]:
            return {topic: len(received.get(topic, [])) for topic in (*BUS_TOPICS, *VIEW_TOPICS)}

        while not enough(counts()):
            # the plant re-publishes its pose at 20 Hz: frames keep coming, so the deadline is checked here
            assert time.monotonic() < deadline, (f"after {timeout} s, messages per topic: {counts()}; advertised: "
                                                 f"{sorted(channel['topic'] for channel in advertised.values())}")
            frame = await asyncio.wait_for(ws.recv(), max(deadline - time.monotonic(), 0.1))
            if isinstance(frame, str):
                op = json.loads(frame)
                assert op["op"] != "status", op  # e.g. "Unknown channel ID": a subscription the server dropped
                if op["op"] == "advertise":
                    wanted = [channel for channel in op["channels"] if channel["topic"] in {*BUS_TOPICS, *VIEW_TOPICS}]
                    advertised |= {channel["id"]: channel for channel in wanted}
                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                        {"id": channel["id"], "channelId": channel["id"]} for channel in wanted]}))
                continue
            opcode, subscription, log_time = struct.unpack_from("<BIQ", frame)
            assert opcode == 1 and log_time > 0  # message data
            received.setdefault(advertised[subscription]["topic"], []).append(frame[13:])
        return info, {channel["topic"]: channel for channel in advertised.values()}, received


@pytest.mark.slow
def test_a_foxglove_client_receives_the_bus_live(tmp_path):
    secrets = LocalSecrets.create(tmp_path / "secrets")
    assert bus_auth(tmp_path) == secrets.auth("view")  # the bridge's identity on this bus: the read-only role
    endpoint, port = f"tcp/127.0.0.1:{free_port()}", free_port()
    course = load_course("default")
    bundle = offline.train(offline.expert_demonstrations(course, n=3, seed=0).pairs).bundle.to_bytes()
    with Supervisor(endpoint, ROBOT, tmp_path, secrets=secrets, echo=False) as group:
        group.start(["router"])
        group.wait_alive(30)
        group.start(["plant", "policy"], args={"plant": ["--realtime-factor", "10", "--watchdog-seconds", "30"]})
        group.wait_alive(60)
        group.start(["foxglove_bridge"], args={"foxglove_bridge": ["--port", str(port)]})  # declares no token
        conf = client_config([endpoint], wait_seconds=10.0, auth=secrets.auth("trainer"))
        with zenoh.open(conf) as trainer, zenoh.open(
                client_config([endpoint], wait_seconds=10.0, auth=secrets.auth("experiment"))) as experiment:
            with serve_bundle(trainer, "m-live", secrets.signer().sign("m-live", bundle, sequence=1)):
                deadline = time.monotonic() + 30
                while query_json(experiment, keys.stats_key(ROBOT, "policy"))[0].get("model_id") != "m-live":
                    assert time.monotonic() < deadline, "the policy did not load the model"
                    time.sleep(0.2)
            start = offline.trial_starts(course, 1, seed=0)[0]
            info, channels, received = asyncio.run(
                _watch(port, lambda: reset(experiment, ROBOT, "default", start=start, seed=11)))

    assert info["op"] == "serverInfo" and info["metadata"]["fg-library"].startswith("foxglove-sdk-python/")
    schemas = foxglove.channel_schemas()
    for topic, channel in channels.items():  # the same channels and schemas as a recording's
        assert channel["encoding"] == "json" and channel["schemaEncoding"] == "jsonschema"
        assert json.loads(channel["schema"]) == schemas[channel["schemaName"]]
    for topic, message_type in BUS_TOPICS.items():
        assert channels[topic]["schemaName"] == foxglove.bus_schema_name(message_type)
    decoded = {topic: [messages.from_json(data, message_type) for data in received.get(topic, [])]
               for topic, message_type in BUS_TOPICS.items()}
    episode = decoded[keys.pose_key(ROBOT)][-1].episode
    assert all(message.episode == episode for messages_ in decoded.values() for message in messages_)
    assert all(command.source == "policy" for command in decoded[keys.cmd_key(ROBOT)])
    assert all(belief.model_id == "m-live" and belief.particles for belief in decoded[keys.belief_key(ROBOT)])
    poses = [pose.seq for pose in decoded[keys.pose_key(ROBOT)]]
    assert poses == sorted(poses) and poses[-1] >= 2
    # the course reached this client though it subscribed after the reset had sent it once
    [scene] = [json.loads(data) for data in received[foxglove.topic(ROBOT, "course")]][:1]
    assert {entity["id"] for entity in scene["entities"]} >= {"walls", "goal", "start"}
    cloud = json.loads(received[foxglove.topic(ROBOT, "particles")][0])
    assert channels[foxglove.topic(ROBOT, "particles")]["schemaName"] == "foxglove.PointCloud" and cloud["data"]


@pytest.mark.slow
def test_mimic_view_serves_the_bus_to_foxglove_beside_its_page(tmp_path):
    secrets = LocalSecrets.create(tmp_path / "secrets")
    endpoint, page_port, foxglove_port = f"tcp/127.0.0.1:{free_port()}", free_port(), free_port()
    with Supervisor(endpoint, ROBOT, tmp_path, secrets=secrets, echo=False) as group:
        group.start(["router"])
        group.wait_alive(30)
        group.start(["plant"], args={"plant": ["--realtime-factor", "10", "--watchdog-seconds", "30"]})
        group.wait_alive(60)
        view = subprocess.Popen([sys.executable, "-m", "services.cli", "view", "--endpoint", endpoint, "--data",
                                 str(tmp_path), "--port", str(page_port), "--foxglove-port", str(foxglove_port)],
                                env=dict(os.environ, PYTHONUNBUFFERED="1"), stdout=subprocess.DEVNULL,
                                stderr=subprocess.PIPE, text=True)
        try:
            with zenoh.open(client_config([endpoint], wait_seconds=10.0, auth=secrets.auth("experiment"))) as bus:
                start = offline.trial_starts(load_course("default"), 1, seed=0)[0]
                info, channels, received = asyncio.run(_watch(
                    foxglove_port, lambda: reset(bus, ROBOT, "default", start=start, seed=5), timeout=30,
                    enough=lambda seen: seen[keys.pose_key(ROBOT)] >= 3 and seen[foxglove.topic(ROBOT, "tf")]
                    and seen[foxglove.topic(ROBOT, "course")]))
            assert httpx.get(f"http://127.0.0.1:{page_port}/stats", timeout=5).json()["service"] == "view"
        finally:
            view.terminate()
            _, stderr = view.communicate(timeout=20)

    assert view.returncode == 0, stderr
    assert info["op"] == "serverInfo"
    [first] = [messages.from_json(data, messages.Pose) for data in received[keys.pose_key(ROBOT)]][:1]
    assert first.robot == ROBOT
    # every channel of the bus's robots from the start (no policy runs here, its channels are there)
    assert set(channels) == {*BUS_TOPICS, *VIEW_TOPICS}
    assert channels[keys.pose_key(ROBOT)]["schemaName"] == foxglove.bus_schema_name(messages.Pose)
    assert "Foxglove WebSocket server on ws://127.0.0.1:%d" % foxglove_port in stderr


def _page_up(port: int) -> bool:
    try:
        return httpx.get(f"http://127.0.0.1:{port}/stats", timeout=1).status_code == 200
    except httpx.HTTPError:
        return False


@pytest.mark.slow
def test_mimic_up_serves_the_bus_to_foxglove_and_a_later_view_draws_the_episode_from_its_first_step(tmp_path):
    endpoint, foxglove_port, page_port = f"tcp/127.0.0.1:{free_port()}", free_port(), free_port()
    course = load_course("default")
    bundle = offline.train(offline.expert_demonstrations(course, n=3, seed=0).pairs).bundle.to_bytes()
    up = Streamed([sys.executable, "-m", "services.cli", "up", "--endpoint", endpoint, "--data", str(tmp_path),
                   "--trainer-port", str(free_port()), "--foxglove-port", str(foxglove_port)])
    view = None
    try:
        wait_for(lambda: up.said("alive on") or up.process.poll() is not None, 120, "mimic up")
        assert up.said("router, plant, logger, trainer, foxglove_bridge alive on"), "".join(up.err)
        assert up.said(f"Foxglove on ws://127.0.0.1:{foxglove_port}")
        secrets = LocalSecrets.load(tmp_path / "secrets")  # made by `mimic up`
        # a policy imitating on mimic up's plant, as `mimic evaluate` runs one on its trial robots
        with Supervisor(endpoint, ROBOT, tmp_path, secrets=secrets, echo=False) as group, \
                zenoh.open(client_config([endpoint], wait_seconds=10.0, auth=secrets.auth("trainer"))) as trainer, \
                zenoh.open(client_config([endpoint], wait_seconds=10.0, auth=secrets.auth("experiment"))) as bus:
            group.start(["policy"])
            group.wait_alive(60)
            with serve_bundle(trainer, "m-up", secrets.signer().sign("m-up", bundle, sequence=1)):
                wait_for(lambda: query_json(bus, keys.stats_key(ROBOT, "policy"))[0].get("model_id") == "m-up", 30,
                         "the policy to load the model")
            start = offline.trial_starts(course, 1, seed=0)[0]
            info, channels, received = asyncio.run(
                _watch(foxglove_port, lambda: reset(bus, ROBOT, "default", start=start, seed=11)))
            # a `mimic view` on the same data folder, started now, leaves Foxglove to `mimic up` (no refusal of
            # the port) and draws the episode from its first step (the plant's history)
            view = Streamed([sys.executable, "-m", "services.cli", "view", "--endpoint", endpoint, "--data",
                             str(tmp_path), "--port", str(page_port)])
            wait_for(lambda: _page_up(page_port) or view.process.poll() is not None, 60, "the view's page")
            assert view.process.poll() is None, "".join(view.err)
            wait_for(lambda: view.said("latest episode so far"), 30, "the view asking the plant")
            with httpx.stream("GET", f"http://127.0.0.1:{page_port}/events", timeout=10) as events:
                first = json.loads(next(line for line in events.iter_lines() if line.startswith("data: "))[6:])
    finally:
        for process in (view, up):
            if process is not None:
                interrupt([process.process], 30)
    assert info["op"] == "serverInfo"
    decoded = {topic: [messages.from_json(data, message_type) for data in received.get(topic, [])]
               for topic, message_type in BUS_TOPICS.items()}
    assert all(command.source == "policy" for command in decoded[keys.cmd_key(ROBOT)])
    assert all(belief.model_id == "m-up" and belief.particles for belief in decoded[keys.belief_key(ROBOT)])
    poses = decoded[keys.pose_key(ROBOT)]
    assert max(pose.seq for pose in poses) >= 2 and all(pose.robot == ROBOT for pose in poses)
    assert f"Foxglove is served by the `mimic up` on {tmp_path} at ws://127.0.0.1:{foxglove_port}" in \
        "".join(view.err)
    step_0 = next(pose for pose in poses if pose.seq == 0)  # subscribed before the reset: it saw step 0
    trail = first["robots"][ROBOT]["trail"]
    assert trail[0][:2] == [step_0.x, step_0.y] and len(trail) > max(pose.seq for pose in poses), view.err
    # the channels of every robot `mimic up` has logins for (its own, the trial robots of `mimic evaluate`) exist
    # from the start
    declared = len(foxglove.robot_channels(ROBOT)) * len(stack_robots(ROBOT))
    assert up.said(f"({declared} channels declared)"), "".join(up.err)


def test_mimic_view_refuses_a_foxglove_port_in_use(tmp_path):
    import socket

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        result = subprocess.run([sys.executable, "-m", "services.cli", "view", "--port", str(free_port()),
                                 "--foxglove-port", str(port), "--data", str(tmp_path)],
                                capture_output=True, text=True, timeout=60)
    assert result.returncode == 1 and f"--foxglove-port {port}" in result.stderr and "nothing started" in result.stderr

"""Foxglove bridge: the bus live in Foxglove (or Lichtblick) over Foxglove's WebSocket protocol, served by the
foxglove-sdk's own server; open ``ws://127.0.0.1:8765`` in Foxglove's "Open connection" dialog.

    main(conf, host="127.0.0.1", port=8765, stop=stop, log=log, robots=["hex1"])

It subscribes to ``mimic/*/mocap/pose``, ``mimic/*/events``, ``mimic/*/cmd/mode`` and ``mimic/*/policy/belief``,
what the read-only ``view`` role may read, and asks a plant for its running episode (``plant/episode``) when a pose
names an episode whose reset it has not seen (it started mid-episode). Each message goes out on the channel a
recording holds it on (services/recordings.py): its key as topic, its JSON form (``messages.to_json``) under the
same JSON Schema, and beside them the Foxglove views of services/foxglove.py under ``mimic/<robot>/foxglove/``
(``tf``, ``pose``, ``body``, ``particles``, and ``course`` on each reset that names a shipped course). The course is
latched: a client that subscribes to a course channel gets its latest scene at once. A message's log time is when
the bridge received it. One thread drains the inbox; malformed messages are counted per key and dropped. Clients
can only watch: no client publishing, services or parameters are offered. With ``liveliness_robot`` it declares
the token ``mimic/<robot>/alive/foxglove_bridge`` (``mimic up`` waits for it).

The channels of ``robots`` exist before the server starts. A channel made while a client is connected is advertised
to it before the foxglove-sdk (0.30) registers it for that client, so a client that subscribes at once may be told
"Unknown channel ID" and never get its messages; a client that connects later is sent every channel race-free. So
the robots a bus can have (its plant logins) are declared up front; a robot not among them still gets its
channels on its first message, with that race for the clients connected at the time.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections import Counter
from collections.abc import Iterable

import foxglove as sdk
import zenoh
from foxglove.websocket import ChannelView, Client, ServerListener

from services import foxglove
from services.courses import shipped_course
from services.zenoh_util import Inbox, OBSERVED, decode_observed, RejectCounter
from shared import keys, messages

#: the liveliness token's service name (``mimic/<robot>/alive/foxglove_bridge``)
SERVICE = "foxglove_bridge"


class FoxgloveBridge:
    """The server's channels, fed by the one thread that drains the inbox (and ``latch``, by the server's
    listener)."""

    def __init__(self, context: sdk.Context, log: logging.Logger, robots: Iterable[str] = ()):
        self.context = context
        self.log = log
        self.rejects = RejectCounter(log, "foxglove_bridge")
        self.received: Counter[str] = Counter()
        self._schemas = {name: sdk.Schema(name=name, encoding="jsonschema", data=json.dumps(schema).encode())
                         for name, schema in foxglove.channel_schemas().items()}
        self._channels: dict[str, sdk.Channel] = {}
        #: course topic -> the latest course scene (JSON text) sent on it
        self._courses: dict[str, bytes] = {}
        #: robot -> the episode of the latest reset seen; the episodes asked of a plant already
        self._episodes: dict[str, str] = {}
        self._asked: set[str] = set()
        for robot in robots:
            for topic, schema in foxglove.robot_channels(keys.validate_robot(robot)).items():
                self._channel(topic, schema)

    @property
    def channel_count(self) -> int:
        return len(self._channels)

    def _channel(self, topic: str, schema: str) -> sdk.Channel:
        channel = self._channels.get(topic)
        if channel is None:
            channel = self._channels[topic] = sdk.Channel(topic, schema=self._schemas[schema],
                                                          message_encoding="json", context=self.context)
        return channel

    def _send(self, topic: str, schema: str, text: bytes, log_time_ns: int) -> None:
        self._channel(topic, schema).log(text, log_time=log_time_ns)

    def handle(self, tag: str, key: str, payload: bytes, received_ns: int) -> str | None:
        """Send one bus sample received on ``key``, and its Foxglove views; the robot whose running episode's reset
        the bridge has not seen and should ask its plant for (once per episode), else None."""
        message = decode_observed(tag, key, payload, self.rejects, self.received)
        if message is None:
            return None
        self._send(key, foxglove.bus_schema_name(type(message)), messages.to_json(message).encode(), received_ns)
        if isinstance(message, messages.Event) and message.kind == "reset":
            self.on_reset(message, received_ns)
        for name, view in foxglove.views(message):
            self._send(foxglove.topic(message.robot, name), foxglove.CHANNELS[name],
                       json.dumps(view, separators=(",", ":")).encode(), received_ns)
        if (isinstance(message, messages.Pose) and self._episodes.get(message.robot) != message.episode
                and message.episode not in self._asked):
            self._asked.add(message.episode)
            return message.robot
        return None

    def on_reset(self, reset: messages.Event, received_ns: int) -> None:
        """A robot's episode began (its reset event, from the bus or the plant's answer): send its course."""
        if self._episodes.get(reset.robot) == reset.episode and foxglove.topic(reset.robot, "course") in self._courses:
            return  # the plant's answer to a question the reset itself answered meanwhile
        self._episodes[reset.robot] = reset.episode
        course = shipped_course(str(reset.detail.get("course", "")))
        if course is not None:
            topic = foxglove.topic(reset.robot, "course")
            scene = json.dumps(foxglove.scene_update(course, int(reset.stamp * 1e9)), separators=(",", ":")).encode()
            self._courses[topic] = scene
            self._send(topic, foxglove.CHANNELS["course"], scene, received_ns)

    def handle_episode(self, key: str, payload: bytes, received_ns: int) -> None:
        """A plant's answer on ``key`` (its ``plant/episode``): its running episode's reset event."""
        try:
            reset = messages.decode_on(key, payload, messages.Event)
        except messages.MessageError as error:
            self.rejects.reject(key, error)
            return
        self.received["episode"] += 1
        if reset.kind == "reset":
            self.on_reset(reset, received_ns)

    def latch(self, topic: str) -> None:
        """A client subscribed to ``topic``: send it the latest course scene if ``topic`` is a course channel. (The
        SDK sends to every subscriber of the channel, so the others get it again: a scene replaces its entities.)"""
        scene = self._courses.get(topic)
        if scene is not None:
            self._channels[topic].log(scene, log_time=time.time_ns())


class _Latch(ServerListener):
    """The server's listener: each subscription to a course channel gets the latest course (on the server's
    threads)."""

    def __init__(self, bridge: FoxgloveBridge):
        self.bridge = bridge

    def on_subscribe(self, client: Client, channel: ChannelView) -> None:
        self.bridge.latch(channel.topic)


def start_server(bridge: FoxgloveBridge, host: str, port: int) -> sdk.WebSocketServer:
    """The foxglove-sdk's WebSocket server of ``bridge``'s channels (``port`` 0: any free one)."""
    return sdk.start_server(name="mimic", host=host, port=port, context=bridge.context,
                            server_listener=_Latch(bridge))


def main(conf: zenoh.Config, host: str, port: int, stop: threading.Event, log: logging.Logger,
         robots: Iterable[str] = (), liveliness_robot: str | None = None) -> None:
    """Serve the bus on ``ws://host:port`` until ``stop`` is set, the channels of ``robots`` declared from the start
    (see the module docstring)."""
    bridge = FoxgloveBridge(sdk.Context(), log, robots)
    server = start_server(bridge, host, port)
    inbox = Inbox()
    try:
        with zenoh.open(conf) as session:
            subscribers = [inbox.subscribe(session, key, tag) for tag, (key, _) in OBSERVED.items()]
            token = (None if liveliness_robot is None
                     else session.liveliness().declare_token(keys.alive_key(liveliness_robot, SERVICE)))
            log.info("Foxglove WebSocket server on ws://%s:%d (%d channels declared)", host, server.port,
                     bridge.channel_count)
            try:
                while not stop.is_set():
                    item = inbox.get(timeout=0.1)
                    if item is None:
                        continue
                    tag, sample = item
                    if tag == "episode":
                        bridge.handle_episode(str(sample.key_expr), sample.payload.to_bytes(), time.time_ns())
                        continue
                    robot = bridge.handle(tag, str(sample.key_expr), sample.payload.to_bytes(), time.time_ns())
                    if robot is not None:
                        inbox.query(session, keys.episode_key(robot), "episode")
            finally:
                if token is not None:
                    token.undeclare()
                for subscriber in subscribers:
                    subscriber.undeclare()
    finally:
        server.stop()
    log.info("Foxglove bridge stopped (received %s, rejected %d)", dict(bridge.received), bridge.rejects.total)

"""Foxglove bridge: the bus live in Foxglove (or Lichtblick) over Foxglove's WebSocket protocol, served by the
foxglove-sdk's own server; open ``ws://127.0.0.1:8765`` in Foxglove's "Open connection" dialog.

    main(conf, host="127.0.0.1", port=8765, stop=stop, log=log)

It subscribes to ``mimic/*/mocap/pose``, ``mimic/*/events``, ``mimic/*/cmd/mode`` and ``mimic/*/policy/belief``,
what the read-only ``view`` role may read, and declares nothing on the bus. Each message goes out on the channel a
recording holds it on (services/recordings.py): its key as topic, its JSON form (``messages.to_json``) under the
same JSON Schema, and beside them the Foxglove views of services/foxglove.py under ``mimic/<robot>/foxglove/``
(``tf``, ``pose``, ``body``, ``particles``, and ``course`` on each reset that names a shipped course, sent again
every ``COURSE_PERIOD`` seconds for a client that connects later). A channel is advertised when its first message
arrives; a message's log time is when the bridge received it. One thread drains the inbox; malformed messages are
counted per key and dropped. Clients can only watch: no client publishing, services or parameters are offered.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections import Counter

import foxglove as sdk
import zenoh

from services import foxglove
from services.courses import shipped_course
from services.zenoh_util import Inbox, OBSERVED, decode_observed, RejectCounter
from shared import messages

DEFAULT_PORT = 8765
#: seconds between two sends of each robot's course (a client sees it this long after it subscribes, at most)
COURSE_PERIOD = 1.0


class FoxgloveBridge:
    """The server's channels, fed by the one thread that drains the inbox."""

    def __init__(self, context: sdk.Context, log: logging.Logger):
        self.context = context
        self.log = log
        self.rejects = RejectCounter(log, "foxglove_bridge")
        self.received: Counter[str] = Counter()
        self._schemas = {name: sdk.Schema(name=name, encoding="jsonschema", data=json.dumps(schema).encode())
                         for name, schema in foxglove.channel_schemas().items()}
        self._channels: dict[str, sdk.Channel] = {}
        #: course topic -> the latest course scene (JSON text) sent on it
        self._courses: dict[str, bytes] = {}

    def _send(self, topic: str, schema: str, text: bytes, log_time_ns: int) -> None:
        channel = self._channels.get(topic)
        if channel is None:
            channel = self._channels[topic] = sdk.Channel(topic, schema=self._schemas[schema],
                                                          message_encoding="json", context=self.context)
        channel.log(text, log_time=log_time_ns)

    def handle(self, tag: str, key: str, payload: bytes, received_ns: int) -> None:
        """Send one bus sample received on ``key``, and its Foxglove views."""
        message = decode_observed(tag, key, payload, self.rejects, self.received)
        if message is None:
            return
        self._send(key, foxglove.bus_schema_name(type(message)), messages.to_json(message).encode(), received_ns)
        if isinstance(message, messages.Event) and message.kind == "reset":
            course = shipped_course(str(message.detail.get("course", "")))
            if course is not None:
                topic = foxglove.topic(message.robot, "course")
                scene = json.dumps(foxglove.scene_update(course, int(message.stamp * 1e9)),
                                   separators=(",", ":")).encode()
                self._courses[topic] = scene
                self._send(topic, foxglove.CHANNELS["course"], scene, received_ns)
        for name, view in foxglove.views(message):
            self._send(foxglove.topic(message.robot, name), foxglove.CHANNELS[name],
                       json.dumps(view, separators=(",", ":")).encode(), received_ns)

    def resend_courses(self, now_ns: int) -> None:
        """Send every robot's latest course again, for the clients that subscribed since it was sent."""
        for topic, scene in self._courses.items():
            self._send(topic, foxglove.CHANNELS["course"], scene, now_ns)


def main(conf: zenoh.Config, host: str, port: int, stop: threading.Event, log: logging.Logger) -> None:
    """Serve the bus on ``ws://host:port`` until ``stop`` is set."""
    context = sdk.Context()
    bridge = FoxgloveBridge(context, log)
    server = sdk.start_server(name="mimic", host=host, port=port, context=context)
    inbox = Inbox()
    try:
        with zenoh.open(conf) as session:
            subscribers = [inbox.subscribe(session, key, tag) for tag, (key, _) in OBSERVED.items()]
            log.info("Foxglove WebSocket server on ws://%s:%d", host, server.port)
            next_course = time.monotonic() + COURSE_PERIOD
            try:
                while not stop.is_set():
                    item = inbox.get(timeout=max(min(0.1, next_course - time.monotonic()), 0.0))
                    if item is not None:
                        tag, sample = item
                        bridge.handle(tag, str(sample.key_expr), sample.payload.to_bytes(), time.time_ns())
                    if time.monotonic() >= next_course:
                        bridge.resend_courses(time.time_ns())
                        next_course = time.monotonic() + COURSE_PERIOD
            finally:
                for subscriber in subscribers:
                    subscriber.undeclare()
    finally:
        server.stop()
    log.info("Foxglove bridge stopped (received %s, rejected %d)", dict(bridge.received), bridge.rejects.total)

"""Logger process: record every demonstration of one robot as one MCAP file and list them on ``mimic/demos``.

A demonstration starts with the plant's ``reset`` event and ends with its goal/collision/help/timeout event;
poses, commands and events in between are written as received (after validation). A new reset while a
demonstration is open, or a shutdown, closes the open file as incomplete.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections import Counter
from pathlib import Path

import zenoh

from services.logger.recorder import DemoRecorder
from services.zenoh_util import Inbox, declare_stats
from shared import demos, keys, messages

_SCHEMA_OF_TAG = {"pose": messages.Pose, "cmd": messages.ModeCommand, "event": messages.Event}


class DemoLogger:
    """The logger's state machine: no demonstration open, one ``DemoRecorder`` writing, or one closing.

    Messages from different publishers may reach the logger in another order than they were sent (each
    goes through its own router queue), so after the outcome event the file stays open for ``linger``
    seconds to take the stragglers stamped before that event; anything stamped later is not part of it.
    """

    def __init__(self, robot: str, data_dir: Path, chunk_size: int, log: logging.Logger, linger: float = 0.5):
        self.robot = robot
        self.directory = Path(data_dir).resolve() / demos.DEMOS_SUBDIR / robot
        self.chunk_size = chunk_size
        self.log = log
        self.linger = linger
        self.recorder: DemoRecorder | None = None
        self.outcome: messages.Event | None = None
        self.close_at = 0.0
        self.rejects = messages.RejectCounter(log, "logger")
        self.received: Counter[str] = Counter()
        self.finished: list[str] = []

    def handle(self, tag: str, key: str, payload: bytes, received_ns: int) -> None:
        message_type = _SCHEMA_OF_TAG[tag]
        try:
            message = messages.decode(payload, message_type)
            if message.robot != keys.robot_of(key):
                raise messages.MessageError(f"robot {message.robot!r} does not match key {key!r}")
        except (messages.MessageError, ValueError) as error:
            self.rejects.reject(key, error)
            return
        self.received[tag] += 1
        if tag == "event" and message.kind == "reset":
            self.tick(force=True)
            if self.recorder is not None:
                self.log.warning("reset before the end of %s: kept as incomplete", self.recorder.path.name)
                self.recorder.abandon("reset")
            self.recorder = DemoRecorder(self.directory, self.robot, message, self.chunk_size)
            self.log.info("recording %s", self.recorder.path.name)
        if self.recorder is None or (self.outcome is not None and message.stamp > self.outcome.stamp):
            self.received["outside_demo"] += 1
            return
        publish_ns = int(message.stamp * 1e9)
        self.recorder.add(key, message_type.__name__, payload, received_ns, publish_ns, getattr(message, "source", ""))
        if tag == "event" and message.kind in messages.TERMINAL_EVENT_KINDS and self.outcome is None:
            self.outcome = message
            self.close_at = time.monotonic() + self.linger

    def tick(self, force: bool = False) -> None:
        """Finish a closing demonstration once its linger time is over (at once with ``force``)."""
        if self.outcome is None or (not force and time.monotonic() < self.close_at):
            return
        path = self.recorder.finish(self.outcome)
        self.finished.append(str(path))
        self.log.info("demonstration ended (%s): %s", self.outcome.kind, path)
        self.recorder, self.outcome = None, None

    def flush(self) -> None:
        if self.recorder is not None:
            self.recorder.flush()

    def close(self) -> None:
        self.tick(force=True)
        if self.recorder is not None:
            self.recorder.abandon("shutdown")
            self.recorder = None

    def listing(self) -> list[dict]:
        return [
            {**demo.metadata, "path": str(demo.path), "complete": demo.complete, "truncated": demo.truncated}
            for demo in demos.list_demos(self.directory.parent.parent, self.robot, include_incomplete=True)
        ]

    def stats(self) -> dict:
        return {
            "service": "logger",
            "robot": self.robot,
            "received": dict(self.received),
            "rejected": dict(self.rejects.counts),
            "rejected_total": self.rejects.total,
            "finished": len(self.finished),
            "recording": None if self.recorder is None else str(self.recorder.path),
        }


def main(
    conf: zenoh.Config,
    robot: str,
    data_dir: Path,
    stop: threading.Event,
    log: logging.Logger,
    chunk_size: int = 4096,
    flush_seconds: float = 1.0,
    linger_seconds: float = 0.5,
) -> None:
    """Record ``robot``'s demonstrations under ``data_dir/demos/<robot>/`` until ``stop`` is set."""
    logger = DemoLogger(robot, data_dir, chunk_size, log, linger_seconds)
    inbox = Inbox()
    with zenoh.open(conf) as session:
        # one subscriber for all three keys: Zenoh keeps the arrival order within a subscription only
        subscriber = inbox.subscribe(session, f"{keys.ROOT}/{robot}/**", "bus")
        tag_of_key = {keys.pose_key(robot): "pose", keys.cmd_key(robot): "cmd", keys.events_key(robot): "event"}
        demos_queryable = inbox.serve(session, keys.DEMOS_KEY, "demos")
        stats = declare_stats(session, keys.stats_key(robot, "logger"), logger.stats, inbox)
        token = session.liveliness().declare_token(keys.alive_key(robot, "logger"))
        log.info("logger for %s writing to %s", robot, logger.directory)
        next_flush = time.monotonic() + flush_seconds
        try:
            while not stop.is_set():
                item = inbox.get(timeout=min(0.1, next_flush - time.monotonic()))
                if item is not None:
                    tag, value = item
                    if tag == "demos":
                        value.reply(keys.DEMOS_KEY, json.dumps(logger.listing()).encode(),
                                    encoding=zenoh.Encoding.APPLICATION_JSON)
                        value.drop()
                    elif str(value.key_expr) in tag_of_key:
                        key = str(value.key_expr)
                        logger.handle(tag_of_key[key], key, value.payload.to_bytes(), time.time_ns())
                    else:
                        logger.received["other_keys"] += 1  # e.g. policy/belief: not part of a demonstration
                logger.tick()
                if time.monotonic() >= next_flush:
                    logger.flush()
                    next_flush = time.monotonic() + flush_seconds
        finally:
            logger.close()
            token.undeclare()
            for entity in (subscriber, demos_queryable, stats):
                entity.undeclare()
    log.info("logger stopped")

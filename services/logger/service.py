"""Logger process: record every episode of one robot as one MCAP file and list them on ``mimic/demos``.

An episode starts with the plant's ``reset`` event and ends with its goal/collision/help/timeout event at its
final pose (the episode tracker of shared/episodes.py follows them: an outcome naming another pose, a forged one
say, is counted in the stats' ``outcomes_dropped`` and ends nothing); every pose, command, event and belief
naming that episode is written once validated, as JSON with its Foxglove views (services/recordings.py); a pose once
per step (the plant's re-publications of the same ``seq`` are counted in ``pose_repeats``, not written), with the
time it was received as its log time and its stamp, the time of its measurement, as its publish time. Messages reach the logger
from several publishers in no guaranteed order, so after the outcome event the file stays open ``linger``
seconds for the episode's stragglers (a command answering its final pose, say); messages naming any other
episode are never part of it. A new reset while an episode is open, or a shutdown, closes the open file as
incomplete. Policy trials are episodes like any other: a logger beside each trial robot's plant records them.

A write that fails (a full or read-only disk, a directory gone) loses that episode's file, never the process or
the files finished before: the episode is counted in ``write_failures`` and named in the stats' ``write_error``
(which ``mimic record`` reports), one log line per failure; the next episode tries again, so recording resumes by
itself when the disk has room again.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections import Counter
from pathlib import Path

import zenoh

from services.recordings import DEMOS_SUBDIR, EpisodeWriter, list_recordings
from services.zenoh_util import Inbox, RejectCounter, declare_stats
from shared import keys, messages
from shared.episodes import EpisodeTracker

_SCHEMA_OF_TAG = {"pose": messages.Pose, "cmd": messages.ModeCommand, "event": messages.Event,
                  "belief": messages.Belief}


class EpisodeLogger:
    """The logger's state: no episode open, one ``EpisodeWriter`` writing, or one lingering after its outcome."""

    def __init__(self, robot: str, data_dir: Path, chunk_size: int, log: logging.Logger, linger: float = 0.5):
        self.robot = robot
        self.data_dir = Path(data_dir).resolve()
        self.directory = self.data_dir / DEMOS_SUBDIR / robot
        self.chunk_size = chunk_size
        self.log = log
        self.linger = linger
        self.tracker = EpisodeTracker()
        self.writer: EpisodeWriter | None = None
        self.close_at: float | None = None
        self.rejects = RejectCounter(log, "logger")
        self.received: Counter[str] = Counter()
        self.finished: list[str] = []
        self.write_failures = 0
        #: the last write failure ("<episode>: <error>"), None once an episode was recorded after it
        self.write_error: str | None = None
        #: what the listing read of each recording, reused while the file is unchanged (services/recordings.py)
        self.listed: dict = {}

    def handle(self, tag: str, key: str, payload: bytes, received_ns: int) -> None:
        message_type = _SCHEMA_OF_TAG[tag]
        try:
            message = messages.decode_on(key, payload, message_type)
        except messages.MessageError as error:
            self.rejects.reject(key, error)
            return
        self.received[tag] += 1
        if tag == "event" and message.kind == "reset":
            self.tick(force=True)
            if self.writer is not None:
                self.log.warning("reset before the end of %s: kept as incomplete", self.writer.path.name)
                self.writer.abandon("reset")
            self.tracker.on_event(message)
            try:
                self.writer = EpisodeWriter(self.directory, self.robot, message, self.chunk_size)
            except OSError as error:
                self._failed(message.episode, error)
            else:
                self.log.info("recording %s", self.writer.path.name)
        if self.writer is None or message.episode != self.writer.episode:
            self.received["outside_episode"] += 1
            return
        try:
            if not self.writer.add(key, message, received_ns, int(message.stamp * 1e9)):
                self.received["pose_repeats"] += 1  # a re-publication of a pose already written
        except OSError as error:
            self._failed(self.writer.episode, error)
            self._drop_writer()
            return
        if tag == "pose":
            self.tracker.observe(message)  # an outcome ends the episode only at its final pose
        elif tag == "event" and message.kind != "reset":
            self.tracker.on_event(message)
        if not self.tracker.running and self.close_at is None:  # the episode's outcome
            self.close_at = time.monotonic() + self.linger

    def _failed(self, episode: str, error: OSError) -> None:
        self.write_failures += 1
        self.write_error = f"{episode}: {type(error).__name__}: {error}"
        self.log.error("cannot record episode %s (%s); the next episode tries again", episode, error)

    def _drop_writer(self) -> None:
        """Give up the open file after a failed write (its finished chunks stay readable)."""
        try:
            self.writer.abandon("write error")
        except OSError:
            pass
        self.writer, self.close_at = None, None

    def tick(self, force: bool = False) -> None:
        """Finish an ended episode's file once its linger time is over (at once with ``force``)."""
        if self.close_at is None or (not force and time.monotonic() < self.close_at):
            return
        try:
            path = self.writer.finish(self.tracker.outcome)
        except OSError as error:
            self._failed(self.writer.episode, error)
            self._drop_writer()
            return
        self.finished.append(str(path))
        self.write_error = None
        self.log.info("episode ended (%s): %s", self.tracker.outcome.kind, path)
        self.writer, self.close_at = None, None

    def flush(self) -> None:
        if self.writer is not None:
            try:
                self.writer.flush()
            except OSError as error:
                self._failed(self.writer.episode, error)
                self._drop_writer()

    def close(self) -> None:
        self.tick(force=True)
        if self.writer is not None:
            try:
                self.writer.abandon("shutdown")
            except OSError as error:
                self._failed(self.writer.episode, error)
            self.writer = None

    def listing(self) -> list[dict]:
        return [
            {**recording.metadata, "id": recording.id, "path": str(recording.path), "complete": recording.complete,
             "truncated": recording.truncated, "steps": recording.steps, "unusable": recording.unusable_reason}
            for recording in list_recordings(self.data_dir, self.robot, self.listed)
        ]

    def stats(self) -> dict:
        return {
            "service": "logger",
            "robot": self.robot,
            "received": dict(self.received),
            "rejected": dict(self.rejects.counts),
            "rejected_total": self.rejects.total,
            "finished": len(self.finished),
            "recording": None if self.writer is None else str(self.writer.path),
            "write_failures": self.write_failures,
            "write_error": self.write_error,
            "outcomes_dropped": dict(self.tracker.dropped),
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
    """Record ``robot``'s episodes under ``data_dir/demos/<robot>/`` until ``stop`` is set."""
    logger = EpisodeLogger(robot, data_dir, chunk_size, log, linger_seconds)
    inbox = Inbox()
    with zenoh.open(conf) as session:
        # one subscriber for all of the robot's keys: Zenoh keeps the arrival order within a subscription only
        subscriber = inbox.subscribe(session, f"{keys.ROOT}/{robot}/**", "bus")
        tag_of_key = {keys.pose_key(robot): "pose", keys.cmd_key(robot): "cmd", keys.events_key(robot): "event",
                      keys.belief_key(robot): "belief"}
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
                        logger.received["other_keys"] += 1  # e.g. stats and liveliness: not part of an episode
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

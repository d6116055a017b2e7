"""Teleop process: the scripted expert demonstrates, one mode command per new measured pose.

    events (reset)  -> a fresh ExpertOperator for the episode's course and seed
    mocap/pose      -> for each new measurement (new ``seq``) of a running episode, one ModeCommand
                       (source=teleop) on cmd/mode
    events (end)    -> stop commanding until the next reset

The expert sees only what travels on the bus: the measured pose and the gait height in the Pose message.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter

import zenoh

from services.zenoh_util import Inbox, declare_stats
from shared import keys, messages
from shared.course import Course
from shared.operator import ExpertOperator


class ExpertTeleop:
    """Which episode is running and which measurement was answered last."""

    def __init__(self, robot: str, log: logging.Logger, course: str = "default"):
        self.robot = robot
        self.log = log
        self.default_course = course
        self.courses: dict[str, Course] = {}
        self.expert: ExpertOperator | None = None
        self.active = False
        self.episode_first_seq = 0
        self.answered_seq = 0
        self.latest: messages.Pose | None = None
        self.command_seq = 0
        self.counters: Counter[str] = Counter()
        self.rejects = messages.RejectCounter(log, "teleop")

    def on_event(self, event: messages.Event) -> messages.ModeCommand | None:
        if event.kind == "reset":
            course_name = str(event.detail.get("course", self.default_course))
            if course_name != self.default_course and course_name not in Course.shipped():
                # never open a file path that arrived over the bus
                raise ValueError(f"unknown course {course_name!r}; expected one of {Course.shipped()}")
            if course_name not in self.courses:
                self.courses[course_name] = Course.load(course_name)
            seed = event.detail.get("seed")
            self.expert = ExpertOperator(self.courses[course_name], seed=seed if isinstance(seed, int) else None)
            self.active = True
            self.episode_first_seq = int(event.detail.get("pose_seq", 0))
            if self.episode_first_seq < self.answered_seq:  # a restarted plant numbers its measurements anew
                self.answered_seq = self.episode_first_seq - 1
            self.counters["episodes"] += 1
            # the first pose may have overtaken the reset event
            if self.latest is not None and self.latest.seq >= self.episode_first_seq:
                return self.on_pose(self.latest)
        elif event.kind in messages.TERMINAL_EVENT_KINDS:
            self.active = False
        return None

    def on_pose(self, pose: messages.Pose) -> messages.ModeCommand | None:
        self.latest = pose
        if not self.active or self.expert is None or pose.seq <= self.answered_seq or pose.seq < self.episode_first_seq:
            return None
        self.answered_seq = pose.seq
        mode = self.expert.act((pose.x, pose.y, pose.theta), pose.height)
        self.command_seq += 1
        self.counters["commands"] += 1
        return messages.ModeCommand(self.robot, self.command_seq, time.time(), int(mode), "teleop")

    def stats(self) -> dict:
        return {
            "service": "teleop",
            "robot": self.robot,
            "counters": dict(self.counters),
            "rejected": dict(self.rejects.counts),
            "rejected_total": self.rejects.total,
            "active": self.active,
        }


def main(conf: zenoh.Config, robot: str, stop: threading.Event, log: logging.Logger, course: str = "default") -> None:
    """Demonstrate with the scripted expert on ``robot`` until ``stop`` is set; ``course`` (a name or a path) is
    accepted in reset events besides the shipped courses."""
    teleop = ExpertTeleop(robot, log, course)
    inbox = Inbox()
    with zenoh.open(conf) as session:
        cmd_pub = session.declare_publisher(keys.cmd_key(robot), encoding=messages.encoding_of(messages.ModeCommand))
        subscribers = [
            inbox.subscribe(session, keys.pose_key(robot), "pose"),
            inbox.subscribe(session, keys.events_key(robot), "event"),
        ]
        stats = declare_stats(session, keys.stats_key(robot, "teleop"), teleop.stats, inbox)
        token = session.liveliness().declare_token(keys.alive_key(robot, "teleop"))
        log.info("expert teleop driving %s", robot)
        try:
            while not stop.is_set():
                item = inbox.get(timeout=0.2)
                if item is None:
                    continue
                tag, sample = item
                key = str(sample.key_expr)
                message_type = messages.Pose if tag == "pose" else messages.Event
                try:
                    message = messages.decode(sample.payload.to_bytes(), message_type)
                    if message.robot != robot:
                        raise messages.MessageError(f"robot {message.robot!r} does not match key {key!r}")
                except messages.MessageError as error:
                    teleop.rejects.reject(key, error)
                    continue
                try:
                    command = teleop.on_pose(message) if tag == "pose" else teleop.on_event(message)
                except ValueError as error:  # e.g. a reset event naming an unknown course
                    teleop.rejects.reject(key, error)
                    continue
                if command is not None:
                    cmd_pub.put(messages.encode(command))
        finally:
            token.undeclare()
            for entity in (*subscribers, stats, cmd_pub):
                entity.undeclare()
    log.info("teleop stopped")

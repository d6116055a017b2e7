"""Teleop process: the scripted expert demonstrates, one mode command per new pose of the running episode.

    events (reset)  -> a fresh ExpertOperator for the episode's course and seed (for the pipe robot, which its
                       reset event names, the demonstrator's rule: shared/pipe.py PipeOperator; for a Gymnasium
                       env, ``gym:<env id>``, its expert ``function(env.unwrapped, observation) -> action`` as a
                       services/gym_experts.py GymOperator on an env of this process's own, never stepped)
    mocap/pose      -> for each pose the episode tracker says is due (shared/episodes.py), one ModeCommand
                       (source=operator) naming that episode and pose on cmd/mode
    events (end)    -> stop commanding until the next reset

In a supervised episode (the reset event's ``supervised``) a policy drives first: the expert only watches until the
plant's ``takeover`` event, then takes the robot over from where it stands and drives on to the goal.

The expert sees only what travels on the bus: the measured pose (a Gymnasium env's whole observation: the pose's
``state``) and the gait height in the Pose message. A step without measurement (occluded markers, a dropped frame)
is answered from the last measurement it had.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter

import zenoh

from services.courses import default_names, load_course, shipped_courses
from services.zenoh_util import Inbox, RejectCounter, declare_stats, message_publisher
from shared import keys, messages
from shared.course import Course
from shared.episodes import EpisodeTracker
from shared.operator import ExpertOperator
from shared.pipe import PipeOperator
from shared.robot import PIPE, RobotSpec, gym_env_id


class ExpertTeleop:
    """The expert of the running episode and the tracker that says which poses it still has to answer."""

    def __init__(self, robot: str, log: logging.Logger, course: str = "default", expert: str | None = None):
        self.robot = robot
        #: a Gymnasium robot's expert (``module:function`` or ``file.py:function``; None: the env's shipped one)
        self.gym_expert = expert
        #: env id -> the GymOperator of that env (made at its first reset)
        self.gym_operators: dict = {}
        #: the running episode's robot when it is a Gymnasium env (its expert takes the observation, all of it)
        self.gym_robot: RobotSpec | None = None
        self.log = log
        self.default_course = course
        self.courses: dict[str, Course] = {}
        self.expert: ExpertOperator | PipeOperator | None = None
        self.tracker = EpisodeTracker()
        self.last_measurement: tuple[float, float, float] | None = None
        #: a supervised episode before its takeover: watch, do not drive; the latest pose seen meanwhile
        self.watching = False
        self.latest: messages.Pose | None = None
        self.command_seq = 0
        self.counters: Counter[str] = Counter()
        self.rejects = RejectCounter(log, "teleop")

    def on_event(self, event: messages.Event) -> messages.ModeCommand | None:
        """Follow a plant event; a reset may release the episode's first pose, which is answered at once."""
        spec = RobotSpec.from_dict(event.robot_spec) if event.kind == "reset" and event.robot_spec else None
        pipe_robot = spec == PIPE
        env_id = None if spec is None else gym_env_id(spec)
        if env_id is not None:
            if event.detail.get("course") != env_id:
                raise ValueError(f"a reset of {spec.name} on course {event.detail.get('course')!r}, not {env_id!r}")
            if env_id not in self.gym_operators:
                import gymnasium  # an optional dependency (mimic[gym]): only a Gymnasium robot needs it

                from services.gym_experts import GymOperator, expert_for

                if env_id not in gymnasium.registry:  # never import a module an id from the bus names
                    raise ValueError(f"{env_id!r} is no registered Gymnasium env")
                self.gym_operators[env_id] = GymOperator(gymnasium.make(env_id), expert_for(env_id, self.gym_expert))
        elif event.kind == "reset" and not pipe_robot:
            course_name = str(event.detail.get("course", self.default_course))
            if course_name not in default_names(self.default_course) and course_name not in shipped_courses():
                # never open a file path that arrived over the bus
                raise ValueError(f"unknown course {course_name!r}; expected one of {shipped_courses()}")
            if course_name not in self.courses:
                self.courses[course_name] = load_course(course_name)
        if event.kind == "takeover" and self.watching and self.tracker.is_current(event.episode):
            return self._take_over(event)
        episode = self.tracker.on_event(event)
        if episode is None:
            again = self.tracker.lost_command(event)
            if again is not None:
                self.counters["commands_sent_again"] += 1
            return again
        self.gym_robot = None if env_id is None else spec
        if env_id is not None:
            self.expert = self.gym_operators[env_id]
            self.expert.reset(seed=episode.seed)
        else:
            self.expert = PipeOperator() if pipe_robot else ExpertOperator(self.courses[course_name], seed=episode.seed)
        self.counters["episodes"] += 1
        self.watching, self.latest, self.last_measurement = bool(episode.detail.get("supervised")), None, None
        if self.watching:
            self.tracker.release_held()
            return None
        first = self.tracker.release_held()
        return None if first is None else self._act(first)

    def on_pose(self, pose: messages.Pose) -> messages.ModeCommand | None:
        if self.watching and self.tracker.is_current(pose.episode):
            self.tracker.observe(pose)
            self.latest = pose
            if pose.measured:
                self.last_measurement = self._measurement(pose)
            return None
        return self._act(pose) if self.tracker.on_pose(pose) else None

    def _take_over(self, event: messages.Event) -> messages.ModeCommand | None:
        """The policy handed the robot over: drive on from the latest measured pose; answer the takeover pose at
        once if it was seen already (else its next re-publication is answered)."""
        self.watching = False
        self.counters["takeovers"] += 1
        if self.last_measurement is not None:
            self.expert.take_over(self.last_measurement)
        latest = self.latest
        if latest is not None and latest.seq == event.detail.get("pose_seq") and self.tracker.on_pose(latest):
            return self._act(latest)
        return None

    def _act(self, pose: messages.Pose) -> messages.ModeCommand | None:
        if pose.measured:
            self.last_measurement = self._measurement(pose)
        if self.last_measurement is None:  # taken over before any measurement: wait for one
            self.counters["no_measurement_yet"] += 1
            return None
        mode = self.expert.act(self.last_measurement, pose.height)
        self.command_seq += 1
        self.counters["commands"] += 1
        command = messages.ModeCommand(robot=self.robot, episode=pose.episode, pose_seq=pose.seq, seq=self.command_seq,
                                       stamp=time.time(), mode=int(mode), source=messages.CommandSource.OPERATOR)
        self.tracker.sent(command)
        return command

    def _measurement(self, pose: messages.Pose) -> tuple[float, ...]:
        """What the expert decides from: a Gymnasium env's observation (its ``n_dims`` entries, in the pose's
        ``state`` or x, y, θ: ``RobotSpec.state_of_pose``), else the pose's (x, y, θ)."""
        if self.gym_robot is None:
            return pose.measurement
        return self.gym_robot.state_of_pose(pose.measurement, pose.state)

    def stats(self) -> dict:
        return {
            "service": "teleop",
            "robot": self.robot,
            "counters": dict(self.counters),
            "rejected": dict(self.rejects.counts),
            "rejected_total": self.rejects.total,
            "active": self.tracker.running,
            "episode": None if self.tracker.current is None else self.tracker.current.id,
        }


def main(conf: zenoh.Config, robot: str, stop: threading.Event, log: logging.Logger, course: str = "default",
         expert: str | None = None) -> None:
    """Demonstrate with the scripted expert on ``robot`` until ``stop`` is set; ``course`` (a name or a path) is
    accepted in reset events besides the shipped courses; ``expert`` is a Gymnasium robot's (None: the shipped
    one of its env)."""
    teleop = ExpertTeleop(robot, log, course, expert)
    inbox = Inbox()
    with zenoh.open(conf) as session:
        cmd_pub = message_publisher(session, keys.cmd_key(robot), messages.ModeCommand)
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

"""Plant process: the simulated hexapod on the bus.

    plant/reset (query ResetRequest) -> a new episode; replies ResetReply, publishes a ``reset`` Event and the pose
    cmd/mode (ModeCommand)           -> one gait step for the command answering the current pose of the current
                                        episode; publishes the new pose at once, then the outcome Event (goal,
                                        collision, help, timeout, naming the final pose as
                                        ``pose_seq``) if the step ended the run
    mocap/pose                        <- the latest pose re-published at ``pose_rate_hz`` (same ``seq``)
    plant/episode (query)             -> the running episode's ``reset`` Event (a follower restarted mid-episode
                                        joins it from there), an error when none runs
    plant/history (query)             -> the latest episode so far, one reply per message: its ``reset`` Event,
                                        its poses (one per step, the latest ``HISTORY_POSES``) and its other
                                        events (the latest ``HISTORY_EVENTS``), each under its schema's encoding;
                                        an observer started mid-episode (the view) draws it from the start
    plant/course (query)              -> ``CourseMap``: the map of the course of the running (else the last, else
                                        the default) episode, for a policy's step guard

A supervised episode (``ResetRequest.supervised``) is a policy trial an operator watches: the policy drives, and
its call for help does not end the episode: the robot stands where it is, the plant publishes a ``takeover``
event naming the pose (``pose_seq``) and from then on executes only the operator's commands (before it, only the
policy's); collisions, the goal and the step limit still end it.

Episodes follow the protocol of shared/messages.py: each reset starts an episode named
``<instance>-<reset counter>`` (the instance a random token of this process, so a restarted plant never reuses
an id), poses are numbered from 0 within it, and a command is executed only if it names this episode and its
current pose. Anything else — an answer to the previous episode, to an older pose, a second answer to the same
pose — is ignored and counted. One command is one step, so the robot never keeps walking on its own. The
watchdog makes a stall visible: when an episode has waited ``watchdog_seconds`` for the command to its current pose
it publishes a ``watchdog`` event naming that pose, counts one trip, and repeats the event every
``watchdog_seconds`` while it waits; the robot holds still (nothing new is published) until a command or a reset
arrives. A driver whose command was lost (a router that died with it in flight) sends it again on the event
(shared/episodes.py), so a lost message costs a stall, never the episode. With ``realtime_factor`` > 0 a step
takes ``step_duration / realtime_factor`` seconds of wall time (its pose is measured, stamped and published when it
is done, and commands arriving meanwhile wait in the inbox); 0 means as fast as possible. A pose's ``stamp`` is
always the time of its measurement, the end of its step.

The plant's ``conditions`` (``PlantConditions``: occlusion, dropout, latency, noise and slip scales) apply to every
simulator it makes, and the reset event's detail names them (``condition_<field>`` entries). A step without a
measurement still publishes its pose, with ``x``, ``y``, ``theta`` and ``measured_seq`` None; with latency
``measured_seq`` is the earlier step the measurement was taken at.
"""

from __future__ import annotations

import dataclasses
import logging
import secrets
import threading
import time
from collections import Counter, deque
from typing import TYPE_CHECKING

import numpy as np
import zenoh

from services.courses import default_names, shipped_courses
from services.plant.pipe import PIPE_COURSE, PipeSim
from services.plant.sim import HexapodSim, PlantConditions
from services.zenoh_util import Inbox, RejectCounter, declare_stats, message_publisher
from shared import gait, keys, messages
from shared.robot import HEXAPOD, PIPE, RobotSpec, gym_env_id

if TYPE_CHECKING:
    from services.plant.gym import BusGymPlant


#: the poses and the events (besides the reset) of the latest episode that ``plant/history`` answers, at most
HISTORY_POSES = 2000
HISTORY_EVENTS = 100


class Plant:
    """Episode state of one robot: the simulator, the latest measurement and the counters."""

    def __init__(self, robot: str, course: str, mocap_noise: tuple[float, float, float], max_steps: int,
                 log: logging.Logger, conditions: PlantConditions = PlantConditions(),
                 robot_spec: RobotSpec = HEXAPOD, success_return: float | None = None):
        if robot_spec not in (HEXAPOD, PIPE) and gym_env_id(robot_spec) is None:
            raise ValueError(f"the plant simulates the hexapod, the pipe robot or a Gymnasium env, not "
                             f"{robot_spec.name!r}")
        #: a Gymnasium env's id (its one course), None for the hexapod and the pipe robot
        self.env_id = gym_env_id(robot_spec)
        #: a Gymnasium episode's success return (None: the env spec's threshold)
        self.success_return = success_return
        self.robot = robot
        #: the robot this plant simulates, named in every reset event
        self.robot_spec = robot_spec
        self.default_course = course
        self.mocap_noise = mocap_noise
        self.max_steps = max_steps
        self.conditions = conditions
        self.log = log
        self.sims: dict[str, HexapodSim | PipeSim | BusGymPlant] = {}
        self.sim: HexapodSim | PipeSim | BusGymPlant | None = None
        self.course = course
        self.seed: int | None = None
        #: this process's part of every episode id
        self.instance = secrets.token_hex(4)
        self.episode = ""
        self.reset_event: messages.Event | None = None
        #: the latest episode's poses (one per step, as published) and its events after the reset
        self.history_poses: deque[messages.Pose] = deque(maxlen=HISTORY_POSES)
        self.history_events: deque[messages.Event] = deque(maxlen=HISTORY_EVENTS)
        self.pose: messages.Pose | None = None
        self.active = False
        #: whose commands the running episode executes: None anyone's, "policy" or "operator" (supervised)
        self.driver: str | None = None
        self.event_seq = 0
        #: when the plant began waiting for the command to its current pose, and when it last said so
        self.waiting_since = time.monotonic()
        self.last_watchdog: float | None = None
        self.counters: Counter[str] = Counter()
        self.rejects = RejectCounter(log, "plant")
        if self.env_id is not None:
            self._sim_for(self.env_id)  # an env or conditions that do not fit fail at start-up, not at a reset

    def _sim_for(self, course: str) -> HexapodSim | PipeSim | BusGymPlant:
        if self.env_id is not None:
            if course != self.env_id:
                raise ValueError(f"unknown course {course!r}; the Gymnasium robot runs course {self.env_id!r}")
            if course not in self.sims:
                from services.plant.gym import BusGymPlant  # Gymnasium is an optional dependency (mimic[gym])

                self.sims[course] = BusGymPlant(self.env_id, self.success_return, conditions=self.conditions)
            return self.sims[course]
        if self.robot_spec == PIPE:
            if course != PIPE_COURSE:
                raise ValueError(f"unknown course {course!r}; the pipe robot runs course {PIPE_COURSE!r}")
            if course not in self.sims:
                self.sims[course] = PipeSim(max_steps=self.max_steps, conditions=self.conditions)
            return self.sims[course]
        if course not in default_names(self.default_course) and course not in shipped_courses():
            raise ValueError(
                f"unknown course {course!r}; expected one of {shipped_courses()} or {self.default_course!r}"
            )
        if course not in self.sims:
            self.sims[course] = HexapodSim(course, mocap_noise=self.mocap_noise, max_steps=self.max_steps,
                                           conditions=self.conditions)
        return self.sims[course]

    def _measurement(self, measured: np.ndarray | None, info: dict, seq: int, mode: int, source: str) -> messages.Pose:
        """The pose message of step ``seq``: the robot's status, and the measurement the sim delivered, if any."""
        x = y = theta = state = None
        if measured is not None:
            x, y, theta, state = self.robot_spec.pose_fields(measured)
        return messages.Pose(robot=self.robot, episode=self.episode, seq=seq, stamp=time.time(), x=x, y=y, theta=theta,
                             measured_seq=info["measured_seq"], height=info["height"], mode=mode, source=source,
                             state=state)

    def event(self, kind: messages.EventKind, robot_spec: dict | None = None, **detail) -> messages.Event:
        self.event_seq += 1
        event = messages.Event(robot=self.robot, episode=self.episode, seq=self.event_seq, stamp=time.time(), kind=kind,
                               detail=detail, robot_spec=robot_spec)
        if kind != messages.EventKind.RESET:
            self.history_events.append(event)
        return event

    def _step_to(self, pose: messages.Pose) -> None:
        """The robot stands at ``pose`` now (a new step, or the same step measured when its duration is over)."""
        if self.history_poses and self.history_poses[-1].seq == pose.seq:
            self.history_poses.pop()
        self.history_poses.append(pose)
        self.pose = pose

    def history(self) -> list[messages.Pose | messages.Event]:
        """The latest episode so far: its reset event, poses and other events (empty before the first reset)."""
        if self.reset_event is None:
            return []
        return [self.reset_event, *self.history_poses, *self.history_events]

    def _true_pose_detail(self, info: dict) -> dict:
        """The exact pose (a longer state's first three entries), the steps and the distance walked, or a
        Gymnasium episode's return and outcome (success, failure, ...)."""
        x, y, theta, _ = self.robot_spec.pose_fields(info["true_pose"])
        detail = {"true_x": x, "true_y": y, "true_theta": theta, "steps": int(info["steps"])}
        if "distance" in info:
            detail["distance"] = float(info["distance"])
        if "return" in info:
            detail["return"] = float(info["return"])
        if info.get("gym_outcome") is not None:
            detail["gym_outcome"] = str(info["gym_outcome"])
        return detail

    def course_map(self) -> messages.CourseMap:
        """The map of the current course: the running or last episode's, else the default one."""
        if not self.robot_spec.step_guard:
            raise ValueError(f"the {self.robot_spec.name} robot has no course map")
        sim = self.sim or self._sim_for(self.course)
        return messages.CourseMap(robot=self.robot, course=self.course, layout=sim.course.to_dict())

    def reset(self, request: messages.ResetRequest) -> tuple[messages.Pose, messages.Event]:
        """Start an episode; ``ValueError`` for an unknown course or a blocked start pose."""
        sim = self._sim_for(request.course)
        if request.start is not None and self.robot_spec == HEXAPOD:
            xmin, ymin, xmax, ymax = sim.course.bounds
            if not (xmin <= request.start[0] <= xmax and ymin <= request.start[1] <= ymax):
                raise ValueError(f"start {request.start[:2]} is outside course {request.course!r} "
                                 f"bounds x in [{xmin}, {xmax}], y in [{ymin}, {ymax}]")
        measured, info = sim.reset(seed=request.seed, options={"start": request.start})
        self.sim, self.course, self.seed = sim, request.course, request.seed
        self.counters["resets"] += 1
        self.episode = f"{self.instance}-{self.counters['resets']}"
        self.history_poses.clear()
        self.history_events.clear()
        standing = gait.walk_mode(info["height"], 0) if self.robot_spec == HEXAPOD else self.robot_spec.initial_mode
        self._step_to(self._measurement(measured, info, 0, standing, ""))
        self.active = True
        self.driver = "policy" if request.supervised else None
        self.wait_for_command()
        event = self.event(messages.EventKind.RESET, robot_spec=self.robot_spec.to_dict(), course=request.course,
                           seed=request.seed, height=info["height"],
                           supervised=request.supervised, **self._true_pose_detail(info),
                           **self.conditions.metadata())
        self.reset_event = event
        return self.pose, event

    def command(self, command: messages.ModeCommand) -> tuple[messages.Pose, messages.Event | None] | None:
        """Execute one step; ``None`` when the command does not answer the current pose of a running episode
        (counted as ignored, by reason)."""
        if not self.active or self.sim is None:
            self.counters["ignored_no_episode"] += 1
            return None
        if command.episode != self.episode:  # e.g. an answer to the previous episode's final pose
            self.counters["ignored_other_episode"] += 1
            return None
        if command.pose_seq != self.pose.seq:  # an answer to an older pose, or a second answer to this one
            self.counters["ignored_not_current_pose"] += 1
            return None
        if self.driver is not None and command.source != self.driver:
            self.counters["ignored_not_driver"] += 1
            return None
        if self.driver == "policy" and command.mode == gait.HELP:  # the operator takes over at this pose
            self.driver = "operator"
            self.counters["takeovers"] += 1
            self.wait_for_command()
            return self.pose, self.event(messages.EventKind.TAKEOVER, course=self.course, seed=self.seed,
                                         pose_seq=self.pose.seq)
        measured, _, _, _, info = self.sim.step(command.mode)
        outcome = info["outcome"]
        self.counters["steps"] += 1
        self.wait_for_command()
        self._step_to(self._measurement(measured, info, self.pose.seq + 1, command.mode, command.source))
        if outcome is None:
            return self.pose, None
        self.active = False
        self.counters[f"outcome_{outcome}"] += 1
        detail = self._true_pose_detail(info)
        if "hit" in info:
            detail["hit"] = str(info["hit"])
        # the final pose's seq: followers accept the outcome only at that pose (shared/episodes.py)
        return self.pose, self.event(messages.EventKind(outcome), course=self.course, seed=self.seed,
                                     mode=command.mode, pose_seq=self.pose.seq, **detail)

    def measured_at(self, stamp: float, outcome: messages.Event | None) -> tuple[messages.Pose, messages.Event | None]:
        """The current pose (and the outcome event of the step that reached it) stamped ``stamp``: a real-time
        step's pose is measured when the step's duration is over, not when the command started it."""
        self._step_to(dataclasses.replace(self.pose, stamp=stamp))
        if outcome is None:
            return self.pose, None
        measured = dataclasses.replace(outcome, stamp=stamp)
        if self.history_events and self.history_events[-1] is outcome:
            self.history_events[-1] = measured
        return self.pose, measured

    def wait_for_command(self) -> None:
        """From now on the plant waits for the command to its current pose (the watchdog counts from here)."""
        self.waiting_since, self.last_watchdog = time.monotonic(), None

    @property
    def watchdog_tripped(self) -> bool:
        """The watchdog has spoken during the current wait."""
        return self.last_watchdog is not None

    def watchdog(self, now: float, timeout: float) -> messages.Event | None:
        """A ``watchdog`` event each ``timeout`` seconds a running episode waits for the command to its current
        pose; the first of a wait counts a trip."""
        if not self.active or now - self.waiting_since < timeout:
            return None
        if self.last_watchdog is not None and now - self.last_watchdog < timeout:
            return None
        if not self.watchdog_tripped:
            self.counters["watchdog_trips"] += 1
            self.log.warning("no command for %.1f s: holding still", now - self.waiting_since)
        self.last_watchdog = now
        return self.event(messages.EventKind.WATCHDOG, idle_seconds=round(now - self.waiting_since, 3),
                          pose_seq=self.pose.seq)

    def stats(self) -> dict:
        return {
            "service": "plant",
            "robot": self.robot,
            "counters": dict(self.counters),
            "rejected": dict(self.rejects.counts),
            "rejected_total": self.rejects.total,
            "active": self.active,
            "driver": self.driver,
            "watchdog_tripped": self.watchdog_tripped,
            "episode": self.episode,
            "pose_seq": None if self.pose is None else self.pose.seq,
        }


def main(
    conf: zenoh.Config,
    robot: str,
    stop: threading.Event,
    log: logging.Logger,
    *,
    course: str,
    pose_rate_hz: float,
    realtime_factor: float,
    watchdog_seconds: float,
    mocap_noise: tuple[float, float, float],
    max_steps: int,
    conditions: PlantConditions,
    robot_spec: RobotSpec = HEXAPOD,
    success_return: float | None = None,
) -> None:
    """Serve ``robot``'s plant (simulating ``robot_spec``: the hexapod, the pipe robot or a Gymnasium env, whose
    episodes succeed at ``success_return``) until ``stop`` is set (the settings' one home is ``PlantSettings``,
    services/plant/__main__.py)."""
    if robot_spec != HEXAPOD and realtime_factor > 0:
        raise ValueError(f"the {robot_spec.name} robot steps as fast as commands come: its realtime factor must be 0")
    env_id = gym_env_id(robot_spec)
    plant = Plant(robot, PIPE_COURSE if robot_spec == PIPE else env_id or course, mocap_noise, max_steps, log,
                  conditions, robot_spec, success_return)
    period = 1.0 / pose_rate_hz
    inbox = Inbox()
    with zenoh.open(conf) as session:
        pose_pub = message_publisher(session, keys.pose_key(robot), messages.Pose)
        event_pub = message_publisher(session, keys.events_key(robot), messages.Event)
        cmd_sub = inbox.subscribe(session, keys.cmd_key(robot), "cmd")
        reset_queryable = inbox.serve(session, keys.reset_key(robot), "reset")
        episode_queryable = inbox.serve(session, keys.episode_key(robot), "episode")
        history_queryable = inbox.serve(session, keys.history_key(robot), "history")
        course_queryable = inbox.serve(session, keys.course_key(robot), "course")
        stats = declare_stats(session, keys.stats_key(robot, "plant"), plant.stats, inbox)
        token = session.liveliness().declare_token(keys.alive_key(robot, "plant"))
        log.info("plant for %s (%s) on course %r (pose %.0f Hz, realtime factor %g, %s)", robot, robot_spec.name,
                 plant.default_course, pose_rate_hz, realtime_factor, conditions)
        next_tick = time.monotonic()
        try:
            while not stop.is_set():
                item = inbox.get(timeout=next_tick - time.monotonic())
                if item is not None:
                    handle(item, plant, pose_pub, event_pub, realtime_factor, period, stop)
                now = time.monotonic()
                if now >= next_tick:
                    if plant.pose is not None:
                        pose_pub.put(messages.encode(plant.pose))
                    event = plant.watchdog(now, watchdog_seconds)
                    if event is not None:
                        event_pub.put(messages.encode(event))
                    next_tick = max(next_tick + period, now)
        finally:
            token.undeclare()
            for entity in (cmd_sub, reset_queryable, episode_queryable, history_queryable, course_queryable, stats,
                           pose_pub, event_pub):
                entity.undeclare()
    log.info("plant stopped")


#: the inbox tags the plant serves (its subscription and queryables in ``main``)
INBOX_TAGS = ("cmd", "reset", "episode", "history", "course")


def handle(item: tuple[str, object], plant: Plant, pose_pub, event_pub, realtime_factor: float, period: float,
           stop: threading.Event) -> None:
    """Hand one inbox item ``(tag, sample or query)`` to its handler; an item of any other tag is a malformed
    message: counted as rejected and dropped (a query is answered with the error)."""
    tag, payload = item
    if tag == "cmd":
        command = decode_command(payload, plant, plant.robot)
        if command is not None:  # commands arriving during a real-time step wait in the inbox
            step(plant, command, pose_pub, event_pub, realtime_factor, period, stop)
    elif tag == "episode":
        reply_with_episode(payload, plant, plant.robot)
    elif tag == "history":
        reply_with_history(payload, plant, plant.robot)
    elif tag == "course":
        reply_with_course(payload, plant, plant.robot)
    elif tag == "reset":
        reply_to_reset(payload, plant, pose_pub, event_pub, plant.robot)
    else:
        error = messages.MessageError(f"inbox item of unknown tag {tag!r}: expected one of {list(INBOX_TAGS)}")
        plant.rejects.reject(f"inbox tag {tag!r}", error)
        if isinstance(payload, zenoh.Query):
            try:
                payload.reply_err(str(error).encode())
            finally:
                payload.drop()


def decode_command(sample: zenoh.Sample, plant: Plant, robot: str) -> messages.ModeCommand | None:
    """The validated command in ``sample``, or ``None`` (counted as rejected)."""
    key = str(sample.key_expr)
    try:
        command = messages.decode(sample.payload.to_bytes(), messages.ModeCommand)
        if command.robot != robot:
            raise messages.MessageError(f"robot {command.robot!r} does not match key {key!r}")
    except messages.MessageError as error:
        plant.rejects.reject(key, error)
        return None
    plant.counters["commands"] += 1
    return command


def step(plant: Plant, command: messages.ModeCommand, pose_pub, event_pub, realtime_factor: float, period: float,
         stop: threading.Event) -> None:
    """Execute one command and publish its pose (and outcome); in real time, re-publish the old pose until the
    step's duration has passed."""
    before = plant.pose
    result = plant.command(command)
    if result is None:
        return
    pose, event = result
    if realtime_factor > 0:
        done = time.monotonic() + plant.sim.gait.step_duration / realtime_factor
        while not stop.is_set() and time.monotonic() < done:
            time.sleep(min(period, max(done - time.monotonic(), 0.0)))
            pose_pub.put(messages.encode(before))
        plant.wait_for_command()  # the step is over only now
        if pose.seq != before.seq:  # and its pose measured only now (a takeover stands at a pose already stamped)
            pose, event = plant.measured_at(time.time(), event)
    pose_pub.put(messages.encode(pose))
    if event is not None:
        event_pub.put(messages.encode(event))


def reply_with_episode(query: zenoh.Query, plant: Plant, robot: str) -> None:
    """Answer one ``plant/episode`` query with the running episode's reset event."""
    try:
        if plant.active and plant.reset_event is not None:
            query.reply(keys.episode_key(robot), messages.encode(plant.reset_event),
                        encoding=messages.encoding_of(messages.Event))
        else:
            query.reply_err(b"no episode is running")
    finally:
        query.drop()


def reply_with_history(query: zenoh.Query, plant: Plant, robot: str) -> None:
    """Answer one ``plant/history`` query: a reply per message of the latest episode, an error before the first."""
    try:
        history = plant.history()
        if not history:
            query.reply_err(b"no episode has run")
        for message in history:
            query.reply(keys.history_key(robot), messages.encode(message),
                        encoding=messages.encoding_of(type(message)))
    finally:
        query.drop()


def reply_with_course(query: zenoh.Query, plant: Plant, robot: str) -> None:
    """Answer one ``plant/course`` query with the map of the plant's current course."""
    try:
        try:
            layout = plant.course_map()
        except ValueError as error:  # a robot without a map
            query.reply_err(str(error).encode())
        else:
            query.reply(keys.course_key(robot), messages.encode(layout), encoding=messages.encoding_of(messages.CourseMap))
    finally:
        query.drop()


def reply_to_reset(query: zenoh.Query, plant: Plant, pose_pub, event_pub, robot: str) -> None:
    """Answer one ``plant/reset`` query: publish the reset event and first pose, reply with the pose."""
    key = keys.reset_key(robot)
    try:
        payload = query.payload.to_bytes() if query.payload is not None else b""
        request = messages.decode(payload, messages.ResetRequest)
        pose, event = plant.reset(request)
    except ValueError as error:  # MessageError included
        plant.rejects.reject(key, error)
        query.reply_err(str(error).encode())
    else:
        event_pub.put(messages.encode(event))
        pose_pub.put(messages.encode(pose))
        reply = messages.ResetReply(course=request.course, seed=request.seed, pose=pose)
        query.reply(key, messages.encode(reply), encoding=messages.encoding_of(messages.ResetReply))
        plant.log.info("episode %d on %r (seed %s)", plant.counters["resets"], request.course, request.seed)
    finally:
        query.drop()

"""What the live view shows, built from decoded bus messages: per robot its latest pose and how long ago it came,
trail, command, belief, the watchdog, help and takeover events where they happened, and the outcome; the courses
they run on, and which services are alive.

    state = ViewState(course_of=shipped_course)
    state.on_pose(pose); state.on_event(event); state.on_command(cmd); state.on_belief(belief)
    version, update = state.changes_since(0)       # everything (a new page, "full"); later: what changed since then

A pose's and a belief's age (``pose_age``, ``belief_age``: seconds since the view received the latest, as of the
update) let a page mark a robot whose plant went quiet or whose policy is gone; the plant re-publishes its pose
every 50 ms, so a pose older than ``STALE_SECONDS`` means the plant or the bus is gone.

Updates are coalesced per robot: a browser that asks ten times a second gets each changed robot's latest state
once, with only the trail points it has not seen, so eight robots at the plant's pose rate cost the page a few
updates a second. Everything is bounded: ``max_robots`` robots, ``trail_limit`` points each, the last
``outcome_limit`` outcomes, the services alive per robot.

A robot without a map (its reset names a description whose ``step_guard`` is False: the pipe robot, a Gymnasium
env) has no place on a course, so the page plots its episode instead: each robot's ``series`` holds, per step, its
state vector (``RobotSpec.state_of_pose``), the belief's mode probabilities and the commanded mode, ``trail_limit``
steps of each, sent like the trail (only the points the page has not seen, everything again after ``restart``).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable

import time

from shared import messages
from shared.course import Course
from shared.gait import HELP, MODE_NAMES, GaitParams
from shared.robot import HEXAPOD, RobotSpec

#: seconds without a pose after which the page marks a robot stale (the plant re-publishes its pose at 20 Hz)
STALE_SECONDS = 2.0
#: events the page marks on the trail where they happened
MARKED_EVENT_KINDS = ("watchdog", "takeover", "help")


def course_geometry(course: Course) -> dict:
    """A course as the page draws it: polylines and polygons in metres, and the box that holds it."""
    def points(array) -> list[list[float]]:
        return [[round(float(x), 4), round(float(y), 4)] for x, y in array]

    return {
        "name": course.name,
        "walls": [{"points": points(wall.points), "thickness": wall.thickness} for wall in course.walls],
        "overhead": [points(p) for p in course.overhead],
        "low": [points(p) for p in course.low],
        "occluded": [points(p) for p in course.occluded],
        "goal": points(course.goal),
        "start": points(course.start.polygon),
        "bounds": [float(v) for v in course.bounds],
    }


class _Series:
    """One quantity over an episode's steps: ``(version, seq, value)`` in step order, the latest ``limit``. A new
    value for the latest step replaces it (the page replaces its last point too; the same value again, as a
    re-published pose brings, changes nothing); one for an earlier step the series lacks goes in its place and
    restarts the series (the page gets it whole again)."""

    def __init__(self, limit: int):
        self.points: deque[tuple[int, int, object]] = deque(maxlen=limit)
        #: the version at which the series last started again
        self.started = 0

    def put(self, version: int, seq: int, value) -> None:
        if not self.points or seq > self.points[-1][1]:
            self.points.append((version, seq, value))
        elif seq == self.points[-1][1]:
            if value != self.points[-1][2]:
                self.points[-1] = (version, seq, value)
        elif all(point[1] != seq for point in self.points):
            limit = self.points.maxlen
            self.points = deque(sorted([*self.points, (version, seq, value)], key=lambda p: p[1])[-limit:],
                                maxlen=limit)
            self.started = version

    def clear(self, version: int) -> None:
        self.points.clear()
        self.started = version

    def since(self, version: int, restarted: bool) -> list[list]:
        return [[seq, value] for v, seq, value in self.points if restarted or v > version]


class _Robot:
    def __init__(self, name: str, trail_limit: int):
        self.name = name
        self.version = 0
        self.episode = ""
        self.course = ""
        self.pose: dict | None = None
        self.seq = -1
        self.command: int | None = None
        self.belief: dict | None = None
        self.outcome: str | None = None
        self.services: set[str] = set()
        #: clock readings of the latest pose and belief received (None: none yet)
        self.pose_at: float | None = None
        self.belief_at: float | None = None
        #: the episode's marked events: {"kind", "x", "y", "seq"}
        self.marks: list[dict] = []
        self.marks_version = 0
        #: (version, x, y, height, seq) of the episode's measured poses
        self.trail: deque[tuple[int, float, float, str, int]] = deque(maxlen=trail_limit)
        #: the version at which the trail last started again (a new episode)
        self.trail_started = 0
        #: the robot its plant runs (the latest reset event's description; none named: the hexapod)
        self.spec: RobotSpec = HEXAPOD
        #: a robot without a map: its episode's state vectors, mode probabilities and commanded modes by step
        self.states, self.beliefs, self.commands = (_Series(trail_limit) for _ in range(3))

    @property
    def series(self) -> tuple[_Series, _Series, _Series]:
        return self.states, self.beliefs, self.commands


class ViewState:
    """The view's state; not thread-safe (the service holds one lock around every call)."""

    def __init__(self, course_of: Callable[[str], Course | None], default_course: str = "",
                 max_robots: int = 64, trail_limit: int = 2000, outcome_limit: int = 50,
                 gait: GaitParams = GaitParams(), clock: Callable[[], float] = time.monotonic,
                 mark_limit: int = 100):
        self.course_of = course_of
        self.clock = clock
        self.mark_limit = mark_limit
        self.default_course = default_course
        self.max_robots = max_robots
        self.trail_limit = trail_limit
        self.gait = gait
        self.version = 0
        self.robots: dict[str, _Robot] = {}
        self.courses: dict[str, tuple[int, dict]] = {}
        self.outcomes: deque[tuple[int, dict]] = deque(maxlen=outcome_limit)
        #: messages about robots beyond ``max_robots``, not shown
        self.robots_over_limit = 0

    def _robot(self, name: str) -> _Robot | None:
        robot = self.robots.get(name)
        if robot is None:
            if len(self.robots) >= self.max_robots:
                self.robots_over_limit += 1
                return None
            robot = self.robots[name] = _Robot(name, self.trail_limit)
            self._use_course(robot, self.default_course)
        self.version += 1
        robot.version = self.version
        return robot

    def _use_course(self, robot: _Robot, name: str) -> None:
        if name and name not in self.courses:
            course = self.course_of(name)
            if course is None:
                return
            self.courses[name] = (self.version, course_geometry(course))
        if name:
            robot.course = name

    def _start_episode(self, robot: _Robot, episode: str) -> None:
        robot.episode = episode
        robot.seq, robot.pose, robot.command, robot.belief, robot.outcome = -1, None, None, None, None
        robot.trail.clear()
        robot.trail_started = self.version
        robot.marks, robot.marks_version = [], self.version
        for series in robot.series:
            series.clear(self.version)

    def _mark(self, robot: _Robot, event: messages.Event) -> None:
        """Mark ``event`` where the robot stood: at the pose it names, else at the robot's latest measured pose; once
        per kind and pose (a watchdog repeats itself while it waits; the plant's history repeats what came live)."""
        seq = int(event.detail.get("pose_seq", robot.seq))
        if any(mark["kind"] == event.kind and mark["seq"] == seq for mark in robot.marks):
            return
        at = next(((x, y) for v, x, y, _, point_seq in reversed(robot.trail) if point_seq <= seq), None)
        if at is None or len(robot.marks) >= self.mark_limit:
            return
        robot.marks.append({"kind": event.kind, "x": at[0], "y": at[1], "seq": seq})
        robot.marks_version = self.version

    def on_event(self, event: messages.Event) -> None:
        robot = self._robot(event.robot)
        if robot is None:
            return
        if event.kind == "reset":
            if event.episode != robot.episode:  # (its first pose may have come first and started it)
                self._start_episode(robot, event.episode)
            self._use_course(robot, str(event.detail.get("course", "")))
            robot.spec = HEXAPOD if event.robot_spec is None else RobotSpec.from_dict(event.robot_spec)
            return
        if event.episode != robot.episode:
            return
        if event.kind in MARKED_EVENT_KINDS:
            self._mark(robot, event)
        if event.kind in messages.TERMINAL_EVENT_KINDS and robot.outcome is None:  # a repeated outcome: once
            robot.outcome = event.kind
            self.outcomes.append((self.version, {"robot": robot.name, "episode": event.episode, "kind": event.kind,
                                                 "steps": outcome_steps(event, robot.seq), "stamp": event.stamp}))

    def on_pose(self, pose: messages.Pose) -> None:
        robot = self._robot(pose.robot)
        if robot is None:
            return
        if pose.episode != robot.episode:  # joined mid-episode, or its reset was missed
            self._start_episode(robot, pose.episode)
        robot.pose_at = self.clock()
        state = self._state_of(robot, pose)
        if state is not None:
            robot.states.put(self.version, pose.seq, state)
        if pose.seq <= robot.seq:  # the plant re-publishes its latest pose, or its history sends an earlier one
            if pose.measured and pose.seq < robot.seq and all(point[4] != pose.seq for point in robot.trail):
                self._insert_step(robot, pose)
            return
        robot.seq = pose.seq
        robot.pose = {"seq": pose.seq, "x": pose.x, "y": pose.y, "theta": pose.theta, "height": pose.height,
                      "mode": pose.mode, "source": pose.source, "measured": pose.measured}
        if not robot.spec.step_guard:
            robot.pose["state"] = state
        if pose.measured:
            robot.trail.append((self.version, pose.x, pose.y, pose.height, pose.seq))

    @staticmethod
    def _state_of(robot: _Robot, pose: messages.Pose) -> list[float] | None:
        """A measured pose's state vector for a robot without a map (None for the hexapod, no measurement, or a
        pose that does not carry the state its robot's description names)."""
        if robot.spec.step_guard or not pose.measured:
            return None
        try:
            return [round(v, 6) for v in robot.spec.state_of_pose(pose.measurement, pose.state)]
        except ValueError:
            return None

    def _insert_step(self, robot: _Robot, pose: messages.Pose) -> None:
        """Put an earlier step the trail lacks in its place (the plant's history, answered after live poses came);
        the page gets the whole trail again."""
        point = (self.version, pose.x, pose.y, pose.height, pose.seq)
        robot.trail = deque(sorted([*robot.trail, point], key=lambda step: step[4])[-self.trail_limit:],
                            maxlen=self.trail_limit)
        robot.trail_started = self.version

    def on_command(self, command: messages.ModeCommand) -> None:
        robot = self._robot(command.robot)
        if robot is not None and command.episode == robot.episode:
            robot.command = command.mode
            if not robot.spec.step_guard:
                robot.commands.put(self.version, command.pose_seq, command.mode)

    def on_belief(self, belief: messages.Belief) -> None:
        robot = self._robot(belief.robot)
        if robot is None or belief.episode != robot.episode:
            return
        robot.belief_at = self.clock()
        robot.belief = {
            "pose_seq": belief.pose_seq,
            "probabilities": {str(mode): p for mode, p in sorted(belief.mode_probabilities.items())},
            "likeliest_mode": belief.likeliest_mode, "share": max(belief.mode_probabilities.values()),
            "mean": list(belief.mean), "spread": list(belief.spread), "model_id": belief.model_id,
            "particles": [[round(x, 4), round(y, 4)] for x, y, _ in belief.particles],
        }
        if not robot.spec.step_guard:
            robot.beliefs.put(self.version, belief.pose_seq, robot.belief["probabilities"])

    def on_alive(self, robot_name: str, service: str, alive: bool) -> None:
        robot = self._robot(robot_name)
        if robot is not None:
            (robot.services.add if alive else robot.services.discard)(service)

    def changes_since(self, version: int) -> tuple[int, dict | None]:
        """(the current version, what changed after ``version``, None if nothing did)."""
        if version >= self.version:
            return self.version, None
        robots, now = {}, self.clock()
        for robot in self.robots.values():
            if robot.version <= version:
                continue
            restarted = version == 0 or robot.trail_started > version
            robots[robot.name] = {
                "episode": robot.episode, "course": robot.course, "pose": robot.pose, "command": robot.command,
                "belief": robot.belief, "outcome": robot.outcome, "services": sorted(robot.services),
                "trail_restart": restarted,
                "robot_spec": {"name": robot.spec.name, "dims": list(robot.spec.dim_names),
                               "units": [dim.unit for dim in robot.spec.dims],
                               "modes": {str(m.code): m.name for m in robot.spec.modes},
                               "map": robot.spec.step_guard},
                "trail": [[x, y, height] for v, x, y, height, _ in robot.trail if restarted or v > version],
                "pose_age": None if robot.pose_at is None else round(now - robot.pose_at, 3),
                "belief_age": None if robot.belief_at is None else round(now - robot.belief_at, 3),
            }
            if restarted or robot.marks_version > version:
                robots[robot.name]["marks"] = list(robot.marks)
            if not robot.spec.step_guard:
                restart = version == 0 or any(series.started > version for series in robot.series)
                robots[robot.name]["series"] = {
                    "restart": restart, "states": robot.states.since(version, restart),
                    "beliefs": robot.beliefs.since(version, restart),
                    "commands": robot.commands.since(version, restart)}
        update = {
            "robots": robots,
            "courses": {name: geometry for name, (v, geometry) in self.courses.items() if v >= version},
            "outcomes": [outcome for v, outcome in self.outcomes if v > version],
        }
        if version == 0:  # a new page, or one whose stream reconnected: this replaces what it holds
            update["full"] = True
            update["stale_seconds"] = STALE_SECONDS
            update["body"] = {"length": self.gait.robot_length, "width": self.gait.robot_width}
            update["modes"] = {str(code): name for code, name in sorted(MODE_NAMES.items())}
        return self.version, update


def outcome_steps(event: messages.Event, latest_seq: int) -> int:
    """The steps an outcome ends its episode after, as its recording counts them (shared/demos.from_poses: the
    final pose's seq, less the call for help that made no move): from the event's ``pose_seq``, which the final
    pose may reach the view after; else the latest pose seen."""
    seq = int(event.detail.get("pose_seq", max(latest_seq, 0)))
    return seq - 1 if event.detail.get("mode") == HELP and seq > 0 else seq

"""What the live view shows, built from decoded bus messages: per robot its latest pose, trail, command, belief
and outcome, the courses they run on, and which services are alive.

    state = ViewState(course_of=shipped_course)
    state.on_pose(pose); state.on_event(event); state.on_command(cmd); state.on_belief(belief)
    version, update = state.changes_since(0)       # everything (a new page); later: what changed since then

Updates are coalesced per robot: a browser that asks ten times a second gets each changed robot's latest state
once, with only the trail points it has not seen, so eight robots at the plant's pose rate cost the page a few
updates a second. Everything is bounded: ``max_robots`` robots, ``trail_limit`` points each, the last
``outcome_limit`` outcomes, the services alive per robot.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable

from shared import messages
from shared.course import Course
from shared.gait import MODE_NAMES, GaitParams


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
        #: (version, x, y, height) of the episode's measured poses
        self.trail: deque[tuple[int, float, float, str]] = deque(maxlen=trail_limit)
        #: the version at which the trail last started again (a new episode)
        self.trail_started = 0


class ViewState:
    """The view's state; not thread-safe (the service holds one lock around every call)."""

    def __init__(self, course_of: Callable[[str], Course | None], default_course: str = "",
                 max_robots: int = 64, trail_limit: int = 2000, outcome_limit: int = 50,
                 gait: GaitParams = GaitParams()):
        self.course_of = course_of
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

    def on_event(self, event: messages.Event) -> None:
        robot = self._robot(event.robot)
        if robot is None:
            return
        if event.kind == "reset":
            self._start_episode(robot, event.episode)
            self._use_course(robot, str(event.detail.get("course", "")))
        elif event.kind in messages.TERMINAL_EVENT_KINDS and event.episode == robot.episode:
            robot.outcome = event.kind
            self.outcomes.append((self.version, {"robot": robot.name, "episode": event.episode, "kind": event.kind,
                                                 "steps": max(robot.seq, 0), "stamp": event.stamp}))

    def on_pose(self, pose: messages.Pose) -> None:
        robot = self._robot(pose.robot)
        if robot is None:
            return
        if pose.episode != robot.episode:  # joined mid-episode, or its reset was missed
            self._start_episode(robot, pose.episode)
        if pose.seq <= robot.seq:  # the plant re-publishes its latest pose
            return
        robot.seq = pose.seq
        robot.pose = {"seq": pose.seq, "x": pose.x, "y": pose.y, "theta": pose.theta, "height": pose.height,
                      "mode": pose.mode, "source": pose.source, "measured": pose.measured}
        if pose.measured:
            robot.trail.append((self.version, pose.x, pose.y, pose.height))

    def on_command(self, command: messages.ModeCommand) -> None:
        robot = self._robot(command.robot)
        if robot is not None and command.episode == robot.episode:
            robot.command = command.mode

    def on_belief(self, belief: messages.Belief) -> None:
        robot = self._robot(belief.robot)
        if robot is None or belief.episode != robot.episode:
            return
        robot.belief = {
            "pose_seq": belief.pose_seq,
            "probabilities": {str(mode): p for mode, p in sorted(belief.mode_probabilities.items())},
            "majority": belief.majority, "share": max(belief.mode_probabilities.values()),
            "mean": list(belief.mean), "spread": list(belief.spread), "model_id": belief.model_id,
            "particles": [[round(x, 4), round(y, 4)] for x, y, _ in belief.particles],
        }

    def on_alive(self, robot_name: str, service: str, alive: bool) -> None:
        robot = self._robot(robot_name)
        if robot is not None:
            (robot.services.add if alive else robot.services.discard)(service)

    def changes_since(self, version: int) -> tuple[int, dict | None]:
        """(the current version, what changed after ``version``, None if nothing did)."""
        if version >= self.version:
            return self.version, None
        robots = {}
        for robot in self.robots.values():
            if robot.version <= version:
                continue
            restarted = version == 0 or robot.trail_started > version
            robots[robot.name] = {
                "episode": robot.episode, "course": robot.course, "pose": robot.pose, "command": robot.command,
                "belief": robot.belief, "outcome": robot.outcome, "services": sorted(robot.services),
                "trail_restart": restarted,
                "trail": [[x, y, height] for v, x, y, height in robot.trail if restarted or v > version],
            }
        update = {
            "robots": robots,
            "courses": {name: geometry for name, (v, geometry) in self.courses.items() if v >= version},
            "outcomes": [outcome for v, outcome in self.outcomes if v > version],
        }
        if version == 0:
            update["body"] = {"length": self.gait.robot_length, "width": self.gait.robot_width}
            update["modes"] = {str(code): name for code, name in sorted(MODE_NAMES.items())}
        return self.version, update

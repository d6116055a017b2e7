"""Headless hexapod plant: pymunk 7 rigid body on the inspection course, one tripod step per command.

    from services.plant.sim import HexapodSim, rollout
    sim = HexapodSim("default", seed=0)
    pose, info = sim.reset(options={"start": (0.4, 0.475, 0.0)})   # pose: the mocap measurement (x, y, θ)
    pose, reward, terminated, truncated, info = sim.step(gait.HS)  # info["outcome"]: None | "goal" | ...

The robot is a 0.36 m × 0.33 m box seen from above (no gravity). A step draws slip noise
(distance, heading, lateral), then drives the dynamic body along the step's arc by setting its
velocity on each physics sub-step; the first contact ends the run with "collision". The gait height
switches the robot's ShapeFilter category at the start of the step, so overhead obstacles (whose mask
holds only the high category) stop the high gait and let the low gait pass under, while walls and low
obstacles stop both. All randomness (start draws, slip, mocap noise) comes from one numpy Generator: runs
are reproducible under a seed.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
import pymunk

from services.courses import load_course
from shared import gait
from shared.course import Course, footprint, triangulate
from shared.gait import GaitParams, wrap_angle

OUTCOMES = ("goal", "collision", "help", "timeout")

# ShapeFilter categories: the robot is in exactly one of the first two, set by its gait height.
_CAT_ROBOT_HIGH, _CAT_ROBOT_LOW, _CAT_SOLID, _CAT_OVERHEAD = 0b0001, 0b0010, 0b0100, 0b1000
_ROBOT_FILTER = {
    "high": pymunk.ShapeFilter(categories=_CAT_ROBOT_HIGH, mask=_CAT_SOLID | _CAT_OVERHEAD),
    "low": pymunk.ShapeFilter(categories=_CAT_ROBOT_LOW, mask=_CAT_SOLID | _CAT_OVERHEAD),
}
_SOLID_FILTER = pymunk.ShapeFilter(categories=_CAT_SOLID, mask=_CAT_ROBOT_HIGH | _CAT_ROBOT_LOW)
_OVERHEAD_FILTER = pymunk.ShapeFilter(categories=_CAT_OVERHEAD, mask=_CAT_ROBOT_HIGH)

# Collision types: one for the robot, one per kind of obstacle so a collision can say what it hit.
_TYPE_ROBOT = 1
_OBSTACLE_TYPES = {"wall": 2, "low": 3, "overhead": 4}


class HexapodSim:
    """The hexapod on a course, stepped one gait command at a time (gymnasium's conventions, headless).

    ``mocap_noise`` is the per-axis std (m, m, rad) of the Gaussian motion-capture error; ``substeps``
    physics steps make up one gait step; ``seed`` (an int, or a Generator used as is) starts the random
    stream. ``reset`` must be called before ``step``. The observation is the measured pose (x, y, θ);
    ``step`` returns ``(observation, reward, terminated, truncated, info)`` with ``info["outcome"]`` one of
    ``OUTCOMES`` or None: goal, collision and help terminate the run, timeout truncates it. The reward is
    always 0.0 (imitation has none).
    """

    def __init__(
        self,
        course: Course | str,
        mocap_noise: tuple[float, float, float] = (0.002, 0.002, 0.01),
        gait: GaitParams = GaitParams(),
        max_steps: int = 150,
        seed: int | np.random.Generator | None = None,
        substeps: int = 8,
    ):
        self.course = course if isinstance(course, Course) else load_course(course, gait)
        noise = np.asarray(mocap_noise, dtype=float)
        if noise.shape != (3,) or not np.all(np.isfinite(noise)) or np.any(noise < 0):
            raise ValueError(f"mocap_noise must be three non-negative stds (x m, y m, θ rad), got {mocap_noise!r}")
        if not isinstance(max_steps, int) or max_steps < 1:
            raise ValueError(f"max_steps must be a positive int, got {max_steps!r}")
        if not isinstance(substeps, int) or substeps < 1:
            raise ValueError(f"substeps must be a positive int, got {substeps!r}")
        self.mocap_noise = noise
        self.gait = gait
        self.max_steps = max_steps
        self.substeps = substeps
        self._rng = np.random.default_rng(seed)
        self._space: pymunk.Space | None = None
        self._outcome: str | None = None

    # ---------------------------------------------------------------- public API

    def reset(
        self, *, seed: int | np.random.Generator | None = None, options: dict | None = None
    ) -> tuple[np.ndarray, dict]:
        """Place the robot (high gait) at ``options["start"]`` (x, y, θ) or, when that is absent or None, at a
        pose drawn from the start region. ``seed`` restarts the random stream; None keeps the current one."""
        options = dict(options or {})
        unknown = sorted(set(options) - {"start"})
        if unknown:
            raise ValueError(f"unknown reset option(s) {unknown}; the only option is 'start' (x, y, θ)")
        start = options.get("start")
        if start is not None:
            pose = np.asarray(start, dtype=float)
            if pose.shape != (3,) or not np.all(np.isfinite(pose)):
                raise ValueError(f"start must be a finite (x, y, θ) triple, got {start!r}")
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        if start is None:
            pose = self.course.start.sample(self._rng)
        self._build_space(pose)
        self._height = "high"
        self._distance = 0.0
        self._steps = 0
        self._outcome = None
        self._hit: str | None = None
        body = footprint(pose, self.gait.robot_length, self.gait.robot_width)
        if float(self.course.polygon_clearance(body, "high")) <= 0.0:
            raise ValueError(f"start pose {tuple(np.round(pose, 3))} overlaps a wall or obstacle")
        return self._measure(), self._info()

    def step(self, mode: int) -> tuple[np.ndarray, float, bool, bool, dict]:
        """Execute one command: a tripod step in a walking mode (1..6), or HELP (-1) which ends the run."""
        if self._space is None:
            raise RuntimeError("call reset() before step()")
        if self._outcome is not None:
            raise RuntimeError(f"the run has ended with {self._outcome!r}; call reset() to start another")
        mode = gait.check_code(mode)
        self._steps += 1
        self._mode = mode
        if mode == gait.HELP:
            self._outcome = "help"
            return self._transition()

        before = self.true_pose
        self._height = gait.height_of(mode)
        self._robot_shape.filter = _ROBOT_FILTER[self._height]
        forward, dtheta = self.gait.nominal_step(mode)
        forward += self._rng.normal(0.0, self.gait.slip_distance_std)
        lateral = self._rng.normal(0.0, self.gait.slip_lateral_std)
        dtheta += self._rng.normal(0.0, self.gait.slip_heading_std)
        self._drive(before, forward, lateral, dtheta)
        after = self.true_pose
        self._distance += float(np.hypot(*(after[:2] - before[:2])))

        if self._hit is not None:
            self._outcome = "collision"
        elif bool(self.course.in_goal(after[:2])):
            self._outcome = "goal"
        elif self._steps >= self.max_steps:
            self._outcome = "timeout"
        return self._transition()

    @property
    def true_pose(self) -> np.ndarray:
        """Current (x, y, θ) of the body, θ wrapped to [−π, π)."""
        body = self._body
        return np.array([body.position.x, body.position.y, float(wrap_angle(body.angle))])

    # ---------------------------------------------------------------- internals

    def _measure(self) -> np.ndarray:
        measured = self.true_pose + self._rng.normal(0.0, 1.0, 3) * self.mocap_noise
        measured[2] = wrap_angle(measured[2])
        return measured

    def _transition(self) -> tuple[np.ndarray, float, bool, bool, dict]:
        """What ``step`` returns: the measured pose, reward 0.0, terminated, truncated, info."""
        terminated = self._outcome in ("goal", "collision", "help")
        return self._measure(), 0.0, terminated, self._outcome == "timeout", self._info()

    def _info(self) -> dict:
        info = {
            "true_pose": self.true_pose,
            "height": self._height,
            "distance": self._distance,
            "steps": self._steps,
            "outcome": self._outcome,
        }
        if self._hit is not None:
            info["hit"] = self._hit
        return info

    def _build_space(self, pose: np.ndarray) -> None:
        """A fresh space per run, so nothing (contact caches included) carries over between runs."""
        space = pymunk.Space()
        space.collision_slop = 1e-4
        static = space.static_body
        shapes: list[pymunk.Shape] = []
        for wall in self.course.walls:
            for a, b in wall.segments:
                shapes.append(self._obstacle(pymunk.Segment(static, tuple(a), tuple(b), 0.5 * wall.thickness), "wall"))
        for kind, polygons in (("low", self.course.low), ("overhead", self.course.overhead)):
            for polygon in polygons:
                for triangle in triangulate(polygon):
                    shapes.append(self._obstacle(pymunk.Poly(static, [tuple(p) for p in triangle]), kind))
        space.add(*shapes)

        length, width = self.gait.robot_length, self.gait.robot_width
        mass = 2.0
        body = pymunk.Body(mass, pymunk.moment_for_box(mass, (length, width)))
        body.position = (float(pose[0]), float(pose[1]))
        body.angle = float(pose[2])
        robot = pymunk.Poly.create_box(body, (length, width))
        robot.collision_type = _TYPE_ROBOT
        robot.filter = _ROBOT_FILTER["high"]
        space.add(body, robot)
        for kind, collision_type in _OBSTACLE_TYPES.items():
            space.on_collision(_TYPE_ROBOT, collision_type, begin=self._on_contact, data=kind)
        self._space, self._body, self._robot_shape = space, body, robot

    @staticmethod
    def _obstacle(shape: pymunk.Shape, kind: str) -> pymunk.Shape:
        shape.collision_type = _OBSTACLE_TYPES[kind]
        shape.filter = _OVERHEAD_FILTER if kind == "overhead" else _SOLID_FILTER
        return shape

    def _on_contact(self, arbiter: pymunk.Arbiter, space: pymunk.Space, kind: str) -> None:
        if self._hit is None:
            self._hit = kind

    def _drive(self, before: np.ndarray, forward: float, lateral: float, dtheta: float) -> None:
        """Move the body along the step's arc in sub-steps; stop at the first contact, then hold still."""
        body, dt = self._body, self.gait.step_duration / self.substeps
        angle0 = body.angle
        for k in range(1, self.substeps + 1):
            fraction = k / self.substeps
            target = gait.apply_step(before, forward * fraction, lateral * fraction, dtheta * fraction)
            body.velocity = ((target[0] - body.position.x) / dt, (target[1] - body.position.y) / dt)
            body.angular_velocity = (angle0 + dtheta * fraction - body.angle) / dt
            self._space.step(dt)
            if self._hit is not None:
                break
        body.velocity = (0.0, 0.0)
        body.angular_velocity = 0.0


@dataclass
class Rollout:
    """One run. Step k takes ``true_poses[k]`` to ``true_poses[k + 1]`` with ``modes[k]``;
    ``heights[k]`` is the gait height after step k (``heights[0]`` is the start height)."""

    true_poses: np.ndarray  # (n + 1, 3)
    measured_poses: np.ndarray  # (n + 1, 3)
    modes: np.ndarray  # (n,) int
    heights: list[str]  # n + 1
    outcome: str
    distance: float


def rollout(
    sim: HexapodSim,
    act: Callable[[np.ndarray, str], int],
    seed: int | None = None,
    start=None,
    feedback: str = "true",
) -> Rollout:
    """Run ``act(pose, height) -> mode`` on ``sim`` until an outcome; ``feedback`` picks the pose it sees
    ("true" for the scripted expert, who stands in for a human watching the robot, or "measured")."""
    if feedback not in ("true", "measured"):
        raise ValueError(f"feedback must be 'true' or 'measured', got {feedback!r}")
    measured, info = sim.reset(seed=seed, options={"start": start})
    true_poses, measured_poses, modes, heights = [info["true_pose"]], [measured], [], [info["height"]]
    terminated = truncated = False
    while not (terminated or truncated):
        mode = act(info["true_pose"] if feedback == "true" else measured, info["height"])
        measured, _, terminated, truncated, info = sim.step(mode)
        true_poses.append(info["true_pose"])
        measured_poses.append(measured)
        modes.append(mode)
        heights.append(info["height"])
    return Rollout(
        true_poses=np.array(true_poses),
        measured_poses=np.array(measured_poses),
        modes=np.array(modes, dtype=int),
        heights=heights,
        outcome=info["outcome"],
        distance=info["distance"],
    )

"""Headless hexapod plant: pymunk 7 rigid body on the inspection course, one tripod step per command.

    from services.plant.sim import HexapodSim, PlantConditions, rollout
    sim = HexapodSim("default", seed=0, conditions=PlantConditions(dropout=0.2, latency_steps=2))
    pose, info = sim.reset(options={"start": (0.4, 0.475, 0.0)})   # pose: the mocap measurement (x, y, θ)
    pose, reward, terminated, truncated, info = sim.step(gait.HS)  # info["outcome"]: None | "goal" | ...
    # pose is None when the step has no measurement; info["measured_seq"] is the step it was taken at

The robot is a 0.36 m × 0.33 m box seen from above (no gravity). A step draws slip noise
(distance, heading, lateral), then drives the dynamic body along the step's arc by setting its
velocity on each physics sub-step; the first contact ends the run with "collision". The gait height
switches the robot's ShapeFilter category at the start of the step, so overhead obstacles (whose mask
holds only the high category) stop the high gait and let the low gait pass under, while walls and low
obstacles stop both. All randomness (start draws, slip, mocap noise, dropouts) comes from one numpy
Generator: runs are reproducible under a seed.

``PlantConditions`` adds sensing and actuation faults, all off by default: occlusion (the course's
``[[occluded]]`` regions always, the overhead obstacles' footprints on request), dropped readings, latency,
and scaled mocap noise and slip. With the default conditions the random stream is the one the plant has always
drawn, so seeded runs are unchanged.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, fields
from typing import Callable, ClassVar

import numpy as np
import pymunk

from services.courses import load_course
from shared import gait
from shared.course import Course, footprint, points_in_polygon, triangulate
from shared.gait import GaitParams
from shared.messages import OUTCOMES
from shared.periodic import wrap_angle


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


@dataclass(frozen=True)
class PlantConditions:
    """Sensing and actuation faults of the plant; the defaults are a fault-free plant.

    ``occlude_overhead``: every overhead obstacle's footprint hides the robot from the motion capture, as the
    course's ``[[occluded]]`` regions always do. ``dropout``: the probability, in [0, 1), that a reading is
    lost, independently per reading. ``latency_steps`` k (0..50): the reading delivered after step t is the one
    taken after step t − k. ``mocap_noise_scale`` multiplies the sim's ``mocap_noise``, ``slip_scale`` the
    gait's three slip stds (both ≥ 0).
    """

    occlude_overhead: bool = False
    dropout: float = 0.0
    latency_steps: int = 0
    mocap_noise_scale: float = 1.0
    slip_scale: float = 1.0

    MAX_LATENCY_STEPS: ClassVar[int] = 50
    #: the prefix of the conditions' names in an episode's metadata (reset event detail, recording metadata)
    METADATA_PREFIX: ClassVar[str] = "condition_"

    def __post_init__(self) -> None:
        if not isinstance(self.occlude_overhead, bool):
            raise ValueError(f"occlude_overhead must be true or false, got {self.occlude_overhead!r}")
        if not _is_number(self.dropout) or not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"dropout must be a probability in [0, 1), got {self.dropout!r}")
        latency = self.latency_steps
        if isinstance(latency, bool) or not isinstance(latency, int) or not 0 <= latency <= self.MAX_LATENCY_STEPS:
            raise ValueError(f"latency_steps must be an int in [0, {self.MAX_LATENCY_STEPS}], got {latency!r}")
        for name in ("mocap_noise_scale", "slip_scale"):
            value = getattr(self, name)
            if not _is_number(value) or value < 0:
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
        for name in ("dropout", "mocap_noise_scale", "slip_scale"):
            object.__setattr__(self, name, float(getattr(self, name)))

    def metadata(self) -> dict[str, bool | int | float]:
        """The conditions as flat scalar entries ``condition_<field>``, for an episode's metadata."""
        return {f"{self.METADATA_PREFIX}{field.name}": getattr(self, field.name) for field in fields(self)}


def _is_number(value) -> bool:
    return not isinstance(value, bool) and isinstance(value, (int, float)) and math.isfinite(value)


#: the simulated motion capture's per-axis std (m, m, rad) and the steps before an episode times out: the defaults
#: of ``HexapodSim`` and so of the plant service (services/plant/__main__.py)
MOCAP_NOISE = (0.002, 0.002, 0.01)
MAX_STEPS = 150


class HexapodSim:
    """The hexapod on a course, stepped one gait command at a time (gymnasium's conventions, headless).

    ``mocap_noise`` is the per-axis std (m, m, rad) of the Gaussian motion-capture error; ``substeps``
    physics steps make up one gait step; ``seed`` (an int, or a Generator used as is) starts the random
    stream; ``conditions`` are the sensing and actuation faults. ``reset`` must be called before ``step``.
    ``step`` returns ``(observation, reward, terminated, truncated, info)`` with ``info["outcome"]`` one of
    ``OUTCOMES`` or None: goal, collision and help terminate the run, timeout truncates it. The reward is
    always 0.0 (imitation has none).

    The observation is the measured pose (x, y, θ), or None when the step delivers no measurement; then
    ``info["measured_seq"]`` is None too, else the step the reading was taken at (0: the reset pose, t: after
    step t). The reset pose is always measured: the robot is placed at a known start. After step t a reading
    of the true pose is taken, with its mocap noise; it is lost when the robot's true centre is in an occluded
    region or it drops out, and a lost reading is never delivered. With latency k, step t delivers the reading
    taken after step t − k, or nothing while t − k < 1.
    """

    def __init__(
        self,
        course: Course | str,
        mocap_noise: tuple[float, float, float] = MOCAP_NOISE,
        gait: GaitParams = GaitParams(),
        max_steps: int = MAX_STEPS,
        seed: int | np.random.Generator | None = None,
        substeps: int = 8,
        conditions: PlantConditions = PlantConditions(),
    ):
        self.course = course if isinstance(course, Course) else load_course(course, gait)
        noise = np.asarray(mocap_noise, dtype=float)
        if noise.shape != (3,) or not np.all(np.isfinite(noise)) or np.any(noise < 0):
            raise ValueError(f"mocap_noise must be three non-negative stds (x m, y m, θ rad), got {mocap_noise!r}")
        if not isinstance(max_steps, int) or max_steps < 1:
            raise ValueError(f"max_steps must be a positive int, got {max_steps!r}")
        if not isinstance(substeps, int) or substeps < 1:
            raise ValueError(f"substeps must be a positive int, got {substeps!r}")
        if not isinstance(conditions, PlantConditions):
            raise ValueError(f"conditions must be a PlantConditions, got {type(conditions).__name__}")
        self.mocap_noise = noise
        self.gait = gait
        self.conditions = conditions
        self._mocap_std = noise * conditions.mocap_noise_scale
        #: slip stds in the order they are drawn: distance, lateral, heading
        self._slip_std = conditions.slip_scale * np.array(
            [gait.slip_distance_std, gait.slip_lateral_std, gait.slip_heading_std])
        self._occluders = self.course.occluded + (self.course.overhead if conditions.occlude_overhead else ())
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
        # readings taken after the last k + 1 steps, the oldest first: the one delivered is k steps old
        self._readings: deque[np.ndarray | None] = deque(maxlen=self.conditions.latency_steps + 1)
        return self._measure(self.true_pose), self._info(measured_seq=0)

    def step(self, mode: int) -> tuple[np.ndarray | None, float, bool, bool, dict]:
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
        forward_slip, lateral, heading_slip = self._rng.normal(0.0, self._slip_std)
        self._drive(before, forward + forward_slip, lateral, dtheta + heading_slip)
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

    def _measure(self, true_pose: np.ndarray) -> np.ndarray:
        """``true_pose`` with the mocap noise."""
        measured = true_pose + self._rng.normal(0.0, 1.0, 3) * self._mocap_std
        measured[2] = wrap_angle(measured[2])
        return measured

    def _reading(self) -> np.ndarray | None:
        """The reading taken after a step: None when the robot is hidden or the reading drops out. The noise is
        drawn either way, so occlusion does not shift the random stream; the dropout draw happens only when
        dropouts are on."""
        true_pose = self.true_pose
        measured = self._measure(true_pose)
        dropout = self.conditions.dropout
        if dropout > 0.0 and self._rng.random() < dropout:
            return None
        if any(points_in_polygon(true_pose[:2], polygon) for polygon in self._occluders):
            return None
        return measured

    def _transition(self) -> tuple[np.ndarray | None, float, bool, bool, dict]:
        """What ``step`` returns: the delivered measurement (or None), reward 0.0, terminated, truncated, info."""
        self._readings.append(self._reading())
        delivered = self._readings[0] if len(self._readings) == self._readings.maxlen else None
        measured_seq = None if delivered is None else self._steps - self.conditions.latency_steps
        terminated = self._outcome in ("goal", "collision", "help")
        return delivered, 0.0, terminated, self._outcome == "timeout", self._info(measured_seq)

    def _info(self, measured_seq: int | None) -> dict:
        info = {
            "true_pose": self.true_pose,
            "height": self._height,
            "distance": self._distance,
            "steps": self._steps,
            "outcome": self._outcome,
            "measured_seq": measured_seq,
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
    ``heights[k]`` is the gait height after step k (``heights[0]`` is the start height; None on a plant without
    gait heights). ``measured_poses[k]`` is the measurement delivered after step k, a row of NaN when there was
    none; ``measured_seq[k]`` is the step it was taken at (k without latency), None when there was none.
    ``distance`` is the path length (the hexapod's; None on a plant that has none), ``episode_return`` the sum of
    the rewards (a Gymnasium plant's; None on the hexapod, whose reward is always 0)."""

    true_poses: np.ndarray  # (n + 1, d)
    measured_poses: np.ndarray  # (n + 1, d)
    measured_seq: list[int | None]  # n + 1
    modes: np.ndarray  # (n,) int
    heights: list[str | None]  # n + 1
    outcome: str
    distance: float | None
    episode_return: float | None = None


def rollout(
    sim,
    act: Callable[[np.ndarray | None, str | None], int],
    seed: int | None = None,
    start=None,
    feedback: str = "true",
) -> Rollout:
    """Run ``act(pose, height) -> mode`` on ``sim`` (a ``HexapodSim``, or any plant with its reset/step and info:
    ``GymPlant``, services/plant/gym.py) until an outcome; ``feedback`` picks the pose it sees ("true" for the
    scripted expert, who stands in for a human watching the robot, or "measured": the delivered measurement, None
    after a step that delivered none)."""
    if feedback not in ("true", "measured"):
        raise ValueError(f"feedback must be 'true' or 'measured', got {feedback!r}")
    measured, info = sim.reset(seed=seed, options={"start": start})
    n_dims = len(info["true_pose"])
    true_poses, measured_poses, modes, heights = [info["true_pose"]], [measured], [], [info.get("height")]
    measured_seq = [info["measured_seq"]]
    terminated = truncated = False
    while not (terminated or truncated):
        mode = act(info["true_pose"] if feedback == "true" else measured, info.get("height"))
        measured, _, terminated, truncated, info = sim.step(mode)
        true_poses.append(info["true_pose"])
        measured_poses.append(np.full(n_dims, np.nan) if measured is None else measured)
        measured_seq.append(info["measured_seq"])
        modes.append(mode)
        heights.append(info.get("height"))
    return Rollout(
        true_poses=np.array(true_poses),
        measured_poses=np.array(measured_poses),
        measured_seq=measured_seq,
        modes=np.array(modes, dtype=int),
        heights=heights,
        outcome=info["outcome"],
        distance=info.get("distance"),
        episode_return=info.get("return"),
    )

"""The commanded step against the course map: the fail-safe that sees walls.

    from shared.guard import GuardConfig, StepGuard, step_is_safe
    guard = StepGuard(course, sigmas=1.75)   # one per episode (GuardConfig.sigmas, in BayesConfig.guard)
    guard.observe(before, mode, after)       # a measured step: how far the robot strayed from its nominal step
    guard.margin_                            # metres a step must keep from obstacles, from the steps seen so far
    guard.is_safe(pose, mode, height)        # the step of ``mode`` from ``pose`` keeps the margin
    guard.is_safe(pose, mode, height, lookahead=True)   # ... and some step from where it ends keeps it too
    guard.is_safe(pose, mode, height, unmeasured=3)     # ``pose`` dead-reckoned over 3 unmeasured steps
    step_is_safe(clearance, mode, height, margin)   # the rule itself, shared with the scripted expert

A data-driven policy imitates the demonstrations' route, but its imitation error is larger than the room the
expert kept from the walls, and under heavier slip a robot drifts into a wall over a few steps while its poses
stay as close to the demonstrated ones as on any successful run (README, "Under stress"). What the policy does
know is where it is and the map of the course it is on. The guard places the robot's footprint where the
commanded mode's slip-free step starts, half-way and where it ends (``gait.step_poses``, the poses the scripted
expert checks) and applies the expert's rule (``step_is_safe``): keep the margin from everything that stops the
step's gait height, mid-step and at its end, and never stand up closer than the margin to an obstacle overhead.
The expert, who knows where it is, may also back away from closer than the margin; the guard may not: a step
along a wall that ends a few millimetres farther from it is no safer under slip.

Under slip a robot can keep the margin step after step and still walk itself into a corner: a step along or
towards a wall that ends just outside the margin leaves, from there, no step that keeps it (every one ends
nearer the wall, or turns away too little). With ``lookahead`` a step passes only if, from where its slip-free
step ends, at least one step passes too (at either gait height, rising or lowering by the usual rule), at the
margin widened by one standard deviation of the step error (the robot may well end that much nearer than the
slip-free step): the policy is told a step leads into a dead end while a step that turns away is still open to it.

The margin is what the nominal step leaves out: ``sigmas`` standard deviations of the footprint's error, from
the errors of the steps measured in this episode (forward, lateral and heading residuals against the nominal
step; the heading error moves a corner by the body's half diagonal), pooled with ``prior_steps`` steps of the
gait's nominal slip. A robot that slips more than its gait says gets a wider margin within a few steps.

Without a measurement (occluded, dropped, or too late) the step is checked from a pose dead-reckoned with the
gait's slip-free steps of the modes executed since the last measurement, not from the filter's estimate: the
learned state model predicts from the demonstrated moves near the estimate, which head the demonstrations' way
even where the robot does not (README, "Without a measurement, and two more courses"). The errors of the ``k``
dead-reckoned steps and of the checked step add up: ``n = k + 1`` steps of forward and lateral error, ``n`` of
heading error at the body's half diagonal, and each heading error turns every later step
(``step_length² · σ_θ² · n(n − 1)/2``), so the margin widens with every step the robot goes unseen and the policy
calls for help rather than walk blind along a wall.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from shared import gait
from shared.course import Course
from shared.periodic import wrap_angle


def _check_in(name: str, value, low: float, high: float, optional: bool = False) -> None:
    """A number (not a bool) in [low, high], or None when ``optional``; else a ValueError naming the setting."""
    if optional and value is None:
        return
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not low <= value <= high:
        either = "None or " if optional else ""
        raise ValueError(f"{name} must be {either}a number in [{low:g}, {high:g}], got {value!r}")


@dataclass(frozen=True)
class GuardConfig:
    """How the Bayesian policy uses the step guard (shared/policy/bayes.py).

    sigmas    -- standard deviations of the measured step error a commanded step keeps from obstacles
    fallback  -- when the guard refuses the likeliest mode, it takes the likeliest other mode whose step it passes
                 and that holds at least this share of the particles, before it calls for help; None: it calls
                 for help at once
    unheld    -- when no mode the particles hold passes (and ``fallback`` is not None), it takes the walking mode
                 nearest the likeliest one whose step it passes (``gait.nearest_modes``) before it calls for help
    lookahead -- a step passes only if some step from where it ends passes too; the guard tries every candidate
                 so, and only when none leaves a step open, the first that passes alone
    """

    sigmas: float = 1.75
    fallback: float | None = 0.0
    unheld: bool = True
    lookahead: bool = True

    def __post_init__(self) -> None:
        _check_in("sigmas", self.sigmas, 0.0, 10.0)
        _check_in("fallback", self.fallback, 0.0, 1.0, optional=True)
        for name in ("unheld", "lookahead"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} must be a bool, got {getattr(self, name)!r}")


def step_is_safe(clearance, mode: int, height: str, margin: float, backing_away: bool = False) -> bool:
    """Whether a step whose footprint clears obstacles by ``clearance`` = (now, mid-step, end) metres, at the
    height of ``mode``, keeps ``margin`` at mid-step and at its end; rising from ``height`` also needs the margin
    where the robot stands. With ``backing_away`` (the scripted expert's correction), a robot already closer than
    the margin may also take a step that ends farther away and keeps a third of it."""
    now, mid, end = clearance
    if gait.height_of(mode) != height and now <= margin:
        return False
    if min(mid, end) > margin:
        return True
    return backing_away and min(mid, end) > margin / 3 and end > now


class StepGuard:
    """One episode's step guard on ``course``: learns its margin from the measured steps (module docstring)."""

    def __init__(self, course: Course, sigmas: float, prior_steps: int = 10):
        if not isinstance(course, Course):
            raise ValueError(f"course must be a Course, got {type(course).__name__}")
        if isinstance(sigmas, bool) or not isinstance(sigmas, (int, float)) or not math.isfinite(sigmas) or sigmas < 0:
            raise ValueError(f"sigmas must be a non-negative number, got {sigmas!r}")
        if isinstance(prior_steps, bool) or not isinstance(prior_steps, int) or prior_steps < 1:
            raise ValueError(f"prior_steps must be a positive int, got {prior_steps!r}")
        self.course = course
        self.sigmas = float(sigmas)
        self.prior_steps = prior_steps
        params = course.gait
        #: summed squared (forward m, lateral m, heading rad) step errors, the prior's included
        self.squares_ = prior_steps * np.array([params.slip_distance_std, params.slip_lateral_std,
                                                params.slip_heading_std]) ** 2
        self.steps_ = prior_steps

    def observe(self, before, mode: int, after) -> None:
        """A step of ``mode`` measured from ``before`` to ``after`` (x, y, θ): its error against the nominal step,
        in the frame of the step's mid heading."""
        before, after = np.asarray(before, dtype=float), np.asarray(after, dtype=float)
        forward, turn = self.course.gait.nominal_step(mode)
        error = after - gait.apply_step(before, forward, 0.0, turn)
        heading = before[2] + 0.5 * turn
        cos, sin = math.cos(heading), math.sin(heading)
        residual = np.array([error[0] * cos + error[1] * sin, -error[0] * sin + error[1] * cos,
                             float(wrap_angle(error[2]))])
        self.squares_ = self.squares_ + residual ** 2
        self.steps_ += 1

    @property
    def step_std_(self) -> float:
        """Metres: the standard deviation of the footprint's step error, from the steps seen so far."""
        return self.std_after(0)

    def std_after(self, unmeasured: int) -> float:
        """Metres: the standard deviation of the footprint's error at the end of the next step, when the pose it
        starts from was dead-reckoned over ``unmeasured`` steps since the last measurement (module docstring)."""
        forward, lateral, heading = self.squares_ / self.steps_
        n = unmeasured + 1  # steps whose errors add up
        params = self.course.gait
        return math.sqrt(n * (forward + lateral) + params.step_length ** 2 * heading * n * (n - 1) / 2
                         + params.half_diagonal ** 2 * n * heading)

    @property
    def margin_(self) -> float:
        """Metres a step keeps from obstacles: ``sigmas`` standard deviations of the footprint's step error."""
        return self.sigmas * self.step_std_

    def is_safe(self, pose, mode: int, height: str, lookahead: bool = False, unmeasured: int = 0) -> bool:
        """The rule (``step_is_safe``) for the slip-free step of ``mode`` from ``pose``, the robot at ``height``;
        with ``lookahead``, some step from where that step ends must pass it too; ``unmeasured``: ``pose`` was
        dead-reckoned over that many steps, which widens the margin (module docstring)."""
        if height not in gait.HEIGHTS:
            raise ValueError(f"height must be one of {gait.HEIGHTS}, got {height!r}")
        if isinstance(unmeasured, bool) or not isinstance(unmeasured, int) or unmeasured < 0:
            raise ValueError(f"unmeasured must be a non-negative int, got {unmeasured!r}")
        std = self.std_after(unmeasured)
        margin = self.sigmas * std
        ahead = margin + std  # the robot may end a standard deviation nearer than the slip-free step
        height_then = gait.height_of(mode)
        # ending farther than this from everything, the straight step from there passes at ``ahead``: a footprint
        # moved by d comes at most d nearer
        room = ahead + self.course.gait.nominal_step(gait.walk_mode(height_then, 0))[0]
        clearance = self._clearances(pose, (mode,))[0]
        if not step_is_safe(clearance, mode, height, margin):
            return False
        if not lookahead or clearance[-1] > room:
            return True
        end = gait.nominal_pose(pose, mode, self.course.gait)
        heights = sorted(gait.HEIGHTS, key=lambda h: h != height_then)  # the same gait first: it mostly passes
        for then in heights:
            modes = [m for m in gait.WALK_MODES if gait.height_of(m) == then]
            clearances = self._clearances(end, modes)
            if any(step_is_safe(c, m, height_then, ahead) for c, m in zip(clearances, modes)):
                return True
        return False

    def _clearances(self, pose, modes) -> np.ndarray:
        """(len(modes), 3) clearances of the slip-free steps of ``modes`` (all of one gait height) from ``pose``."""
        return self.course.clearance(gait.step_poses(pose, modes, self.course.gait), gait.height_of(modes[0]))

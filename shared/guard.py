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

Since issue #32 (docs/fail-safe.md) the margin knows its direction (``directional``): the step is redone with a
one-σ error on each axis in turn (forward, lateral, heading; both ways) and the clearance's drops, combined as
independent errors, are its standard deviation, of which a step keeps ``sigmas``: a step along a wall needs room for
the lateral error and the corners' swing, not the forward error. The step error is learned per gait height
(``per_gait``: each height's steps pooled with ``prior_steps`` of the episode's overall error), and the reading noise
is told apart from the slip (``noise``, ``ResidualNoise``): a step checked from a measured pose strays by its slip
and one reading's noise, where a measured step holds two.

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
    directional, per_gait, noise -- how the margin is learned and applied (``StepGuard``); with ``noise`` the
                 filter's measurement model is also widened to the noise learned (never narrowed below
                 ``BayesConfig.measurement_std``)
    """

    sigmas: float = 1.75
    fallback: float | None = 0.0
    unheld: bool = True
    lookahead: bool = True
    directional: bool = True
    per_gait: bool = True
    noise: bool = True

    def __post_init__(self) -> None:
        _check_in("sigmas", self.sigmas, 0.0, 10.0)
        _check_in("fallback", self.fallback, 0.0, 1.0, optional=True)
        for name in ("unheld", "lookahead", "directional", "per_gait", "noise"):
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
    """One episode's step guard on ``course``: learns the step error from the measured steps and checks a step
    against the map with a margin along each axis of that error (module docstring).

    directional -- the footprint displaced along each axis of the step error (forward, lateral, heading), the
                   clearance's spread combined from the three; False: one pooled radius in every direction
    per_gait    -- the step error learned per gait height (each height's steps pooled with ``prior_steps`` of the
                   episode's overall error); False: one error for both
    noise       -- the measurement noise told apart from the slip (``ResidualNoise``): a step checked from a
                   measured pose strays by the slip and one reading's noise, not the two a measured step holds
    """

    def __init__(self, course: Course, sigmas: float, prior_steps: int = 10, directional: bool = True,
                 per_gait: bool = True, noise: bool = True):
        if not isinstance(course, Course):
            raise ValueError(f"course must be a Course, got {type(course).__name__}")
        if isinstance(sigmas, bool) or not isinstance(sigmas, (int, float)) or not math.isfinite(sigmas) or sigmas < 0:
            raise ValueError(f"sigmas must be a non-negative number, got {sigmas!r}")
        if isinstance(prior_steps, bool) or not isinstance(prior_steps, int) or prior_steps < 1:
            raise ValueError(f"prior_steps must be a positive int, got {prior_steps!r}")
        for name, value in (("directional", directional), ("per_gait", per_gait), ("noise", noise)):
            if not isinstance(value, bool):
                raise ValueError(f"{name} must be a bool, got {value!r}")
        self.course = course
        self.sigmas = float(sigmas)
        self.prior_steps = prior_steps
        self.directional, self.per_gait, self.noise = directional, per_gait, noise
        params = course.gait
        #: summed squared (forward m, lateral m, heading rad) step errors, the prior's included, and their count
        self.squares_ = prior_steps * np.array([params.slip_distance_std, params.slip_lateral_std,
                                                params.slip_heading_std]) ** 2
        self.steps_ = prior_steps
        #: the same per gait height, without the prior (``per_gait``)
        self.gait_squares_ = {height: np.zeros(3) for height in gait.HEIGHTS}
        self.gait_steps_ = {height: 0 for height in gait.HEIGHTS}
        self.noise_ = ResidualNoise(prior_pairs=prior_steps)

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
        height = gait.height_of(mode)
        self.gait_squares_[height] = self.gait_squares_[height] + residual ** 2
        self.gait_steps_[height] += 1
        self.noise_.observe(before, residual, after)

    def axis_variances(self, height: str) -> np.ndarray:
        """(forward m², lateral m², heading rad²) of a measured step's error at gait ``height``: the slip and the
        noise of the two readings it is measured between."""
        overall = self.squares_ / self.steps_
        if not self.per_gait:
            return overall
        return (self.prior_steps * overall + self.gait_squares_[height]) / (self.prior_steps + self.gait_steps_[height])

    @property
    def noise_variance_(self) -> np.ndarray:
        """(forward m², lateral m², heading rad²) of one reading's noise as learned so far (zero without ``noise``)."""
        return self.noise_.variance_ if self.noise else np.zeros(3)

    def step_variances(self, height: str, unmeasured: int = 0) -> np.ndarray:
        """(forward, lateral, heading) variances of where the next step of gait ``height`` ends, against its
        slip-free end, from a pose dead-reckoned over ``unmeasured`` steps: ``n = unmeasured + 1`` steps of slip
        (each heading slip turns the later steps: ``step_length² · σ_θ² · n(n − 1)/2`` laterally) and the noise
        of the one reading they start from."""
        noise = self.noise_variance_
        measured = self.axis_variances(height)
        slip = np.maximum(measured - 2.0 * noise, 0.0)  # a measured step holds the noise of two readings
        n = unmeasured + 1
        turned = self.course.gait.step_length ** 2 * slip[2] * n * (n - 1) / 2
        return n * slip + noise + np.array([0.0, turned, 0.0])

    @property
    def step_std_(self) -> float:
        """Metres: the pooled standard deviation of a high-gait step's footprint error, from the steps seen so far."""
        return self.std_after(0)

    def std_after(self, unmeasured: int, height: str = "high") -> float:
        """Metres: the pooled standard deviation of the footprint's error at the end of the next step of gait
        ``height``, when the pose it starts from was dead-reckoned over ``unmeasured`` steps since the last
        measurement (the heading error moves a corner by the body's half diagonal; module docstring)."""
        forward, lateral, heading = self.step_variances(height, unmeasured)
        return math.sqrt(forward + lateral + self.course.gait.half_diagonal ** 2 * heading)

    @property
    def margin_(self) -> float:
        """Metres a high-gait step keeps from obstacles in one pooled radius: ``sigmas`` standard deviations of the
        footprint's step error (the margin without ``directional``)."""
        return self.sigmas * self.step_std_

    def is_safe(self, pose, mode: int, height: str, lookahead: bool = False, unmeasured: int = 0) -> bool:
        """The rule (``step_is_safe``) for the slip-free step of ``mode`` from ``pose``, the robot at ``height``;
        with ``lookahead``, some step from where that step ends must pass it too; ``unmeasured``: ``pose`` was
        dead-reckoned over that many steps, which widens the margin (module docstring)."""
        if height not in gait.HEIGHTS:
            raise ValueError(f"height must be one of {gait.HEIGHTS}, got {height!r}")
        if isinstance(unmeasured, bool) or not isinstance(unmeasured, int) or unmeasured < 0:
            raise ValueError(f"unmeasured must be a non-negative int, got {unmeasured!r}")
        height_then = gait.height_of(mode)
        if not self._passes(pose, (mode,), height, unmeasured, self.sigmas)[0]:
            return False
        if not lookahead:
            return True
        # the robot may end a standard deviation nearer than the slip-free step: the next step keeps one more
        ahead = self.sigmas + 1.0
        room = ahead * self._reach(height_then, unmeasured) + self.course.gait.nominal_step(
            gait.walk_mode(height_then, 0))[0]
        if self._clearances(pose, (mode,))[0][-1] > room:  # from there the straight step passes in any direction
            return True
        end = gait.nominal_pose(pose, mode, self.course.gait)
        heights = sorted(gait.HEIGHTS, key=lambda h: h != height_then)  # the same gait first: it mostly passes
        for then in heights:
            modes = [m for m in gait.WALK_MODES if gait.height_of(m) == then]
            if self._passes(end, modes, height_then, unmeasured, ahead).any():
                return True
        return False

    def _reach(self, height: str, unmeasured: int) -> float:
        """Metres: the most a one-σ error moves the footprint, the pooled standard deviation without
        ``directional``."""
        return self._bound(height, unmeasured) if self.directional else self.std_after(unmeasured, height)

    def _bound(self, height: str, unmeasured: int) -> float:
        """Metres: how far a one-σ error on any axis can move the footprint (forward, lateral, and the heading's
        turn of the step and of the body's corners), at least the pooled standard deviation."""
        forward, lateral, heading = np.sqrt(self.step_variances(height, unmeasured))
        params = self.course.gait
        return math.sqrt(forward ** 2 + lateral ** 2 + ((params.half_diagonal + params.step_length / 2) * heading) ** 2)

    def _passes(self, pose, modes, height: str, unmeasured: int, sigmas: float) -> np.ndarray:
        """(len(modes),) whether each slip-free step of ``modes`` (all of one gait height) from ``pose`` keeps
        ``sigmas`` standard deviations of its step error: pooled, or along each axis (``directional``)."""
        then = gait.height_of(modes[0])
        clearance = self._clearances(pose, modes)
        pooled = sigmas * self.std_after(unmeasured, then)
        if not self.directional:
            return np.array([step_is_safe(c, m, height, pooled) for c, m in zip(clearance, modes)])
        bound = sigmas * self._reach(then, unmeasured)
        passed = np.array([step_is_safe(c, m, height, bound) for c, m in zip(clearance, modes)])
        # rising still needs the pooled margin where the robot stands (the body may be anywhere about it)
        rising = np.array([then != height and c[0] <= pooled for c in clearance])
        unsure = ~passed & ~rising & (np.minimum(clearance[:, 1], clearance[:, 2]) > 0.0)
        if not unsure.any():
            return passed
        spread = self._directional_spread(pose, [m for m, u in zip(modes, unsure) if u], clearance[unsure],
                                          unmeasured)
        passed[unsure] = np.all(clearance[unsure][:, 1:] > sigmas * spread, axis=1)
        return passed

    def _directional_spread(self, pose, modes, clearance: np.ndarray, unmeasured: int) -> np.ndarray:
        """(len(modes), 2) one standard deviation of the clearance mid-step and at the step's end: the step
        redone with a one-σ error on each axis in turn (forward, lateral, heading; each both ways), the
        clearance's drop per axis, combined as independent errors."""
        params = self.course.gait
        std = np.sqrt(self.step_variances(gait.height_of(modes[0]), unmeasured))
        nominal = np.array([params.nominal_step(m) for m in modes])  # (k, 2) forward, turn
        fractions = np.asarray(gait.STEP_FRACTIONS[1:])  # mid-step and the end
        shifts = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]]) * std  # (6, 3)
        forward = (nominal[:, None, None, 0] + shifts[None, :, None, 0]) * fractions
        lateral = np.broadcast_to(shifts[None, :, None, 1] * fractions, forward.shape)
        turn = (nominal[:, None, None, 1] + shifts[None, :, None, 2]) * fractions
        poses = gait.apply_step(np.asarray(pose, dtype=float), forward, lateral, turn)  # (k, 6, 2, 3)
        displaced = self.course.clearance(poses, gait.height_of(modes[0]))  # (k, 6, 2)
        drop = np.maximum(clearance[:, None, 1:] - displaced, 0.0).reshape(len(modes), 3, 2, 2).max(axis=2)
        return np.sqrt(np.sum(drop ** 2, axis=1))

    def _clearances(self, pose, modes) -> np.ndarray:
        """(len(modes), 3) clearances of the slip-free steps of ``modes`` (all of one gait height) from ``pose``."""
        return self.course.clearance(gait.step_poses(pose, modes, self.course.gait), gait.height_of(modes[0]))


class ResidualNoise:
    """The measurement noise in a sequence of measured steps, told apart from the slip.

    A measured step's error against its nominal step is ``e_k = s_k + n_{k+1} − n_k``: its slip and the noise of
    the two readings it lies between. Slips and noises are independent, so consecutive errors share one reading
    and ``Cov(e_k, e_{k+1}) = −Var(n)`` per axis, while ``Var(e) = Var(s) + 2 Var(n)``. The noise variance is the
    lower confidence bound ``(−Σ p_k − z·√(Σ p_k²)) / (pairs + prior_pairs)`` of the products ``p_k = e_k e_{k+1}``,
    at least 0 and at most half the errors' mean square: under slip alone the products' sum wanders about 0, and
    slip taken for noise would narrow the margin, so only what lies ``z`` = 1 standard error below 0 counts, and the
    prior (no noise) is the conservative side.
    """

    def __init__(self, prior_pairs: int = 10, z: float = 1.0):
        self.prior_pairs = prior_pairs
        self.z = z
        self.products_ = np.zeros(3)
        self.product_squares_ = np.zeros(3)
        self.squares_ = np.zeros(3)
        self.pairs_ = 0
        self._last: tuple[np.ndarray, np.ndarray] | None = None  # (the residual, the pose it ended at)

    def observe(self, before: np.ndarray, residual: np.ndarray, after: np.ndarray) -> None:
        """The error ``residual`` of a step measured from ``before`` to ``after``; it pairs with the last one when
        that step ended at the same reading."""
        if self._last is not None and np.array_equal(self._last[1], before):
            product = self._last[0] * residual
            self.products_ = self.products_ + product
            self.product_squares_ = self.product_squares_ + product ** 2
            self.squares_ = self.squares_ + 0.5 * (self._last[0] ** 2 + residual ** 2)
            self.pairs_ += 1
        self._last = (residual, np.array(after, dtype=float))

    @property
    def variance_(self) -> np.ndarray:
        """(3,) the noise variance per axis (forward m², lateral m², heading rad²)."""
        if self.pairs_ == 0:
            return np.zeros(3)
        below = -self.products_ - self.z * np.sqrt(self.product_squares_)
        estimate = np.maximum(below, 0.0) / (self.pairs_ + self.prior_pairs)
        return np.minimum(estimate, 0.5 * self.squares_ / self.pairs_)

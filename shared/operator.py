"""Scripted expert operator: stands in for the human with the joystick who demonstrates the course.

    from shared.operator import ExpertOperator
    expert = ExpertOperator(course, seed=3)
    expert.reset()
    mode = expert.act(true_pose, height)          # one gait mode code per step
    mode = expert.act(None, height)               # no pose this step: it acts on the last pose it had

Like the paper's operator, it sees the true pose and the whole course, including what the robot's state
does not hold (where the overhead obstacle starts). Each step it follows the route by pure pursuit
(steers at a point ``lookahead`` metres ahead along the route, which also corrects drift), lowers the
gait before an overhead obstacle and rises once clear of it, and checks the predicted footprint of
the step against the course: a step that would come closer than ``safety_margin`` to anything is
replaced by the safest acceptable alternative, and if nothing is safe it calls for help (-1).

Human variability comes from a personality drawn at every ``reset`` (lookahead, turn threshold, how early
it ducks and how late it rises), noisy judgement of the heading error, and an occasional sub-optimal
step, so ten demonstrations are alike but not identical. Everything is seeded.
"""

from __future__ import annotations

import numpy as np

from shared import gait
from shared.course import Course
from shared.gait import GaitParams
from shared.guard import step_is_safe
from shared.periodic import wrap_angle

_TURNS = (0, 1, -1)


class ExpertOperator:
    """Route-following expert. Ranges (low, high) are sampled uniformly per run at ``reset``.

    lookahead: pursuit distance along the route (m). heading_tolerance: heading error, in turn
    steps, above which it turns. judgement_noise: std (rad) of its heading-error estimate.
    lower_margin / rise_margin: footprint distance (m) to an overhead obstacle at which it ducks /
    rises. blunder_rate: chance per step of a sub-optimal (but safe) turn choice.
    """

    def __init__(
        self,
        course: Course,
        seed: int | np.random.Generator | None = None,
        gait_params: GaitParams = GaitParams(),
        lookahead: tuple[float, float] = (0.30, 0.45),
        heading_tolerance: tuple[float, float] = (0.45, 0.75),
        judgement_noise: float = 0.04,
        lower_margin: tuple[float, float] = (0.05, 0.25),
        rise_margin: tuple[float, float] = (0.02, 0.15),
        blunder_rate: float = 0.04,
        safety_margin: float = 0.03,
    ):
        self.course = course
        self.seed = seed
        self.gait_params = gait_params
        self.lookahead = lookahead
        self.heading_tolerance = heading_tolerance
        self.judgement_noise = judgement_noise
        self.lower_margin = lower_margin
        self.rise_margin = rise_margin
        self.blunder_rate = blunder_rate
        self.safety_margin = safety_margin
        self._rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
        points = course.route_points
        self._route = points
        self._route_s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])
        self._low_rows = np.array([gait.is_low(mode) for mode in gait.WALK_MODES])
        self.reset()

    def reset(self, seed: int | None = None) -> None:
        """Start a new demonstration: draw this run's personality and go back to the route start."""
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        for name in ("lookahead", "heading_tolerance", "lower_margin", "rise_margin"):
            low, high = getattr(self, name)
            setattr(self, name + "_", float(self._rng.uniform(low, high)))
        self.progress_ = 0.0
        self.last_pose_: np.ndarray | None = None

    def act(self, true_pose, height: str) -> int:
        """Mode code for the next step given the robot's (x, y, θ) and current gait height; ``true_pose`` None
        (the step brought the expert no pose: a dropped or occluded measurement) acts on the last pose it had."""
        if height not in gait.HEIGHTS:
            raise ValueError(f"height must be one of {gait.HEIGHTS}, got {height!r}")
        if true_pose is None:
            if self.last_pose_ is None:
                raise ValueError("no pose yet this run: the expert acts on the last pose it had, and had none")
            pose = self.last_pose_
        else:
            pose = np.asarray(true_pose, dtype=float)
            if pose.shape != (3,) or not np.all(np.isfinite(pose)):
                raise ValueError(f"true_pose must be a finite (x, y, θ) triple or None, got {true_pose!r}")
            self.last_pose_ = pose
        self._update_progress(pose[:2])
        target = self._route_point(self.progress_ + self.lookahead_)
        heading_error = float(wrap_angle(np.arctan2(*(target - pose[:2])[::-1]) - pose[2]))
        clearances, overhead = self._step_clearances(pose)
        wanted_height = self._wanted_height(height, overhead_now=overhead[0, 0], overhead_ahead=overhead[0, 2])

        judged_error = heading_error + self._rng.normal(0.0, self.judgement_noise)
        threshold = self.heading_tolerance_ * self.gait_params.turn_angle
        turn = int(np.sign(judged_error)) if abs(judged_error) > threshold else 0
        if self._rng.random() < self.blunder_rate:
            turn = int(self._rng.choice([t for t in _TURNS if t != turn]))

        # Try the intended step first, then the other turns ordered by how well they point at the target.
        heights = [wanted_height] if wanted_height == "low" else ["high", "low"]
        for candidate_height in heights:
            others = sorted(
                (t for t in _TURNS if t != turn),
                key=lambda t: abs(wrap_angle(heading_error - t * self.gait_params.turn_angle)),
            )
            for candidate_turn in [turn, *others]:
                mode = gait.walk_mode(candidate_height, candidate_turn)
                clearance = clearances[gait.WALK_MODES.index(mode)]
                if step_is_safe(clearance, mode, height, self.safety_margin, backing_away=True):
                    return mode
        return gait.HELP

    # ---------------------------------------------------------------- internals

    def take_over(self, position) -> None:
        """Drive on from ``position`` (x, y), where a policy handed the robot over midway: the progress becomes
        the closest route point anywhere on the route, not only just ahead of the last one."""
        position = np.asarray(position, dtype=float)[:2]
        if position.shape != (2,) or not np.all(np.isfinite(position)):
            raise ValueError(f"position must be a finite (x, y), got {position!r}")
        distance, s = self._closest_on(slice(0, len(self._route) - 1), position)
        self.progress_ = float(s[int(np.argmin(distance))])

    def _update_progress(self, position: np.ndarray) -> None:
        """Arc length of the closest route point, searched only forward so the progress never jumps back."""
        current = int(np.searchsorted(self._route_s, self.progress_, side="right") - 1)
        segments = len(self._route) - 1
        distance, s = self._closest_on(slice(min(current, segments - 1), min(current + 2, segments)), position)
        self.progress_ = max(self.progress_, float(s[int(np.argmin(distance))]))

    def _closest_on(self, window: slice, position: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per route segment in ``window``: the distance from ``position`` and the arc length of its closest point."""
        a, b = self._route[:-1][window], self._route[1:][window]
        ab = b - a
        t = np.clip(np.sum((position - a) * ab, axis=1) / np.sum(ab * ab, axis=1), 0.0, 1.0)
        distance = np.linalg.norm(a + t[:, None] * ab - position, axis=1)
        return distance, self._route_s[:-1][window] + t * np.linalg.norm(ab, axis=1)

    def _route_point(self, s: float) -> np.ndarray:
        s = min(s, self._route_s[-1])
        return np.array([np.interp(s, self._route_s, self._route[:, 0]), np.interp(s, self._route_s, self._route[:, 1])])

    def _leg_height(self) -> str:
        """Gait height the route asks for on the leg the robot is on."""
        leg_end = int(np.searchsorted(self._route_s, self.progress_, side="right"))
        return self.course.route[min(leg_end, len(self.course.route) - 1)].height

    def _wanted_height(self, height: str, overhead_now: float, overhead_ahead: float) -> str:
        """Low on low legs and when the next straight step nears an overhead obstacle; rise only clear of them."""
        if self._leg_height() == "low":
            return "low"
        approaching = overhead_ahead < self.lower_margin_ and overhead_ahead < overhead_now
        still_under = height == "low" and min(overhead_now, overhead_ahead) < self.rise_margin_
        return "low" if approaching or still_under else "high"

    def _step_clearances(self, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """For each walking mode (rows in ``gait.WALK_MODES`` order), the clearance at the current pose,
        mid-step and end of a nominal step, at that mode's height; and the same poses' overhead clearance."""
        poses = gait.step_poses(pose, gait.WALK_MODES, self.gait_params)
        # Nothing farther than the widest margin matters to the decision.
        within = 2.0 * max(self.lower_margin[1], self.rise_margin[1], self.safety_margin)
        low = self.course.clearance(poses, "low", within)
        overhead = self.course.overhead_clearance(poses, within)
        high = np.minimum(low, overhead)
        return np.where(self._low_rows[:, None], low, high), overhead

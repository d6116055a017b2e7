"""The step guard (shared/guard.py): the expert's step rule, the margin learned from measured steps, and the
commanded step checked against the course map."""

import math

import numpy as np
import pytest

from services.courses import load_course
from shared import gait
from shared.guard import StepGuard, step_is_safe

MARGIN = 0.03


@pytest.fixture(scope="module")
def course():
    return load_course("default")


def test_the_rule_keeps_the_margin_or_backs_away_and_never_rises_close_to_an_obstacle():
    assert step_is_safe((0.10, 0.08, 0.05), gait.HS, "high", MARGIN)
    assert not step_is_safe((0.10, 0.05, 0.02), gait.HS, "high", MARGIN)  # ends inside the margin
    assert not step_is_safe((0.03, 0.025, 0.025), gait.HS, "high", MARGIN)  # into the margin, not away
    assert step_is_safe((0.015, 0.02, 0.025), gait.HS, "high", MARGIN, backing_away=True)  # the expert backs away
    assert not step_is_safe((0.015, 0.02, 0.025), gait.HS, "high", MARGIN)  # the guard does not let it
    assert not step_is_safe((0.02, 0.015, 0.005), gait.HS, "high", MARGIN)  # closer still
    assert not step_is_safe((0.0, 0.2, 0.2), gait.HS, "low", MARGIN)  # standing up under an obstacle
    assert step_is_safe((0.0, 0.2, 0.2), gait.HS, "high", MARGIN)  # the same step without rising


def test_the_margin_starts_at_the_gaits_slip_and_widens_with_the_slip_measured(course):
    params = course.gait
    guard = StepGuard(course, sigmas=2.0, prior_steps=10)
    nominal = 2.0 * math.sqrt(params.slip_distance_std ** 2 + params.slip_lateral_std ** 2
                              + (params.half_diagonal * params.slip_heading_std) ** 2)
    assert guard.margin_ == pytest.approx(nominal)
    pose = np.array([1.0, 1.0, 0.3])
    for _ in range(10):  # exact nominal steps: the pooled error shrinks
        after = gait.nominal_pose(pose, gait.HF, params)
        guard.observe(pose, gait.HF, after)
        pose = after
    assert guard.margin_ == pytest.approx(nominal / math.sqrt(2))
    for _ in range(20):  # each step 6 cm to the side of where it should have ended
        after = gait.nominal_pose(pose, gait.HS, params)
        after[:2] += 0.06 * np.array([-math.sin(pose[2]), math.cos(pose[2])])
        guard.observe(pose, gait.HS, after)
        pose = after
    assert guard.margin_ > 2.0 * 0.06 * math.sqrt(20 / 40)


def test_a_step_into_a_wall_is_refused_and_one_along_the_corridor_is_not(course):
    guard = StepGuard(course, sigmas=2.0)
    wall_x = 2.6  # the default course's first corridor ends in a wall at x = 2.6 (thickness 0.05)
    facing = np.array([wall_x - 0.025 - course.gait.robot_length / 2 - course.gait.step_length - 0.01, 0.475, 0.0])
    assert not guard.is_safe(facing, gait.HS, "high")  # its end would stop 1 cm short of the wall
    back = facing - [0.2, 0.0, 0.0]
    assert guard.is_safe(back, gait.HS, "high")
    with pytest.raises(ValueError, match="height"):
        guard.is_safe(back, gait.HS, "middle")


def test_with_lookahead_a_step_into_a_dead_end_is_refused_while_a_turn_away_is_not(course):
    guard = StepGuard(course, sigmas=2.0)
    params = course.gait
    wall_x = 2.6

    def facing_the_wall(room):
        """Facing the wall at the first corridor's end; the straight step ends ``room`` outside the margin."""
        return np.array([wall_x - 0.025 - params.robot_length / 2 - params.step_length - guard.margin_ - room,
                         0.475, 0.0])

    cornered = facing_the_wall(0.02)
    assert guard.is_safe(cornered, gait.HS, "high")  # the step alone keeps the margin
    assert not guard.is_safe(cornered, gait.HS, "high", lookahead=True)  # but from its end every step closes in
    assert guard.is_safe(cornered, gait.HR, "high", lookahead=True)  # a turn leaves room to go on
    assert guard.is_safe(facing_the_wall(0.2), gait.HS, "high", lookahead=True)
    assert guard.step_std_ == pytest.approx(guard.margin_ / 2.0)


def test_standing_up_under_the_pipe_rack_is_refused(course):
    guard = StepGuard(course, sigmas=2.0)
    rack = course.overhead[0]
    under = np.array([*rack.mean(axis=0), 0.0])
    assert guard.is_safe(under, gait.LS, "low")
    assert not guard.is_safe(under, gait.HS, "low")


@pytest.mark.parametrize("kwargs, message", [({"sigmas": -1.0}, "sigmas"), ({"sigmas": True}, "sigmas"),
                                             ({"sigmas": 1.0, "prior_steps": 0}, "prior_steps")])
def test_bad_settings_are_refused(course, kwargs, message):
    with pytest.raises(ValueError, match=message):
        StepGuard(course, **kwargs)
    with pytest.raises(ValueError, match="Course"):
        StepGuard("default", 1.0)


def test_a_dead_reckoned_pose_widens_the_margin_with_every_step_unseen(course):
    guard = StepGuard(course, sigmas=2.0)
    params = course.gait
    forward, lateral, heading = params.slip_distance_std, params.slip_lateral_std, params.slip_heading_std
    assert guard.std_after(0) == pytest.approx(guard.step_std_)
    for unseen in (1, 4):
        n = unseen + 1  # the errors of n steps add up, and each heading error turns the steps after it
        turned = params.step_length ** 2 * heading ** 2 * n * (n - 1) / 2
        expected = math.sqrt(n * (forward ** 2 + lateral ** 2) + turned + params.half_diagonal ** 2 * n * heading ** 2)
        assert guard.std_after(unseen) == pytest.approx(expected)
    assert guard.std_after(0) < guard.std_after(1) < guard.std_after(4)
    wall_x = 2.6  # facing the first corridor's end: the straight step ends 1 cm outside the measured margin
    near = np.array([wall_x - 0.025 - params.robot_length / 2 - params.step_length - guard.margin_ - 0.01, 0.475, 0.0])
    assert guard.is_safe(near, gait.HS, "high") and not guard.is_safe(near, gait.HS, "high", unmeasured=1)
    with pytest.raises(ValueError, match="unmeasured"):
        guard.is_safe(near, gait.HS, "high", unmeasured=-1)

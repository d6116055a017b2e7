"""The step guard (shared/guard.py): the expert's step rule, the margin learned from measured steps, and the
commanded step checked against the course map."""

import math

import numpy as np
import pytest

from services.courses import load_course
from shared import gait
from shared.guard import GuardConfig, ResidualNoise, StepGuard, step_is_safe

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
    guard = StepGuard(course, sigmas=2.0, prior_steps=10, per_gait=False)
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
    guard = StepGuard(course, sigmas=2.0, directional=False)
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


def _slipping(guard: StepGuard, scale: float, mode: int = gait.HS) -> StepGuard:
    """``guard`` after 40 measured steps of ``mode`` whose slip is the gait's times ``scale`` on every axis."""
    params, rng = guard.course.gait, np.random.default_rng(3)
    pose = np.array([5.0, 5.0, 0.0])
    std = scale * np.array([params.slip_distance_std, params.slip_lateral_std, params.slip_heading_std])
    for _ in range(40):
        forward, turn = params.nominal_step(mode)
        slip = rng.normal(0.0, std)
        after = gait.apply_step(pose, forward + slip[0], slip[1], turn + slip[2])
        guard.observe(pose, mode, after)
        pose = after
    return guard


#: the default course's first corridor: its south wall's face is at y = 0.05 (clearance 0.285 m at y = 0.475)
SOUTH_FACE = 0.475 - 0.285 - 0.165


def test_the_directional_margin_lets_a_step_run_along_a_wall_the_pooled_radius_refuses(course):
    pooled = _slipping(StepGuard(course, sigmas=1.75, directional=False), 2.5)
    directional = _slipping(StepGuard(course, sigmas=1.75), 2.5)
    half_width = course.gait.robot_width / 2
    along = np.array([0.6, SOUTH_FACE + half_width + 0.04, 0.0])  # heading east, its side 4 cm from the wall
    assert float(course.clearance(gait.nominal_pose(along, gait.HS), "high")) == pytest.approx(0.04)
    assert 0.04 < pooled.margin_  # one pooled radius: every step 4 cm from a wall is too close
    assert not pooled.is_safe(along, gait.HS, "high")
    assert directional.is_safe(along, gait.HS, "high")  # sideways the step strays by its lateral error only
    closer = along - [0.0, 0.02, 0.0]  # 2 cm from the wall: too close in any direction
    assert not directional.is_safe(closer, gait.HS, "high")
    # heading 20° into the wall 8 cm from it, the straight step closes in and is refused; the left turn away passes
    into = np.array([0.6, SOUTH_FACE + half_width + 0.08, -math.radians(20.0)])
    assert not directional.is_safe(into, gait.HS, "high") and not directional.is_safe(into, gait.HR, "high")
    assert directional.is_safe(into, gait.HF, "high")


def test_a_wall_ahead_needs_the_forward_error_and_a_wall_beside_the_lateral(course):
    """The margin knows its direction: a robot that slips only sideways is held back from walls beside it, not
    from a wall ahead."""
    guard = StepGuard(course, sigmas=2.0, per_gait=False, noise=False)
    guard.squares_ = guard.steps_ * np.array([1e-8, 0.03 ** 2, 1e-8])  # 3 cm lateral error, nothing else
    params = course.gait
    facing = np.array([2.6 - 0.025 - params.robot_length / 2 - params.step_length - 0.02, 0.475, 0.0])
    assert guard.is_safe(facing, gait.HS, "high")  # 2 cm short of the wall ahead: no forward error to fear
    beside = np.array([0.6, SOUTH_FACE + params.robot_width / 2 + 0.04, 0.0])
    assert not guard.is_safe(beside, gait.HS, "high")  # 4 cm beside a wall, at 2 × 3 cm sideways: refused
    assert not StepGuard(course, sigmas=2.0, directional=False, per_gait=False, noise=False).is_safe(
        facing, gait.HS, "high")  # the pooled radius refuses the step towards the wall ahead too


def test_the_step_error_is_learned_per_gait(course):
    guard = _slipping(StepGuard(course, sigmas=1.75, noise=False), 3.0, mode=gait.LS)  # the low gait slips
    low, high = guard.axis_variances("low"), guard.axis_variances("high")
    assert np.all(low > high)  # the high gait has not slipped: its error is pooled from fewer low-gait steps
    assert guard.std_after(0, "low") > guard.std_after(0, "high")
    shared = _slipping(StepGuard(course, sigmas=1.75, noise=False, per_gait=False), 3.0, mode=gait.LS)
    assert np.allclose(shared.axis_variances("low"), shared.axis_variances("high"))


def test_the_reading_noise_is_told_apart_from_the_slip():
    rng = np.random.default_rng(0)
    slip, noise = np.array([0.01, 0.01, 0.02]), np.array([0.01, 0.01, 0.05])
    readings = rng.normal(0.0, noise, (2001, 3))
    learner = ResidualNoise(prior_pairs=10)
    for k in range(2000):  # a step's error: its slip and the noise of the readings it lies between
        learner.observe(readings[k], rng.normal(0.0, slip) + readings[k + 1] - readings[k], readings[k + 1])
    assert np.all(learner.variance_ < 1.1 * noise ** 2) and np.all(learner.variance_ > 0.75 * noise ** 2)
    quiet = ResidualNoise()
    for k in range(2000):  # slip only: no noise is found
        quiet.observe(np.full(3, float(k)), rng.normal(0.0, slip), np.full(3, float(k + 1)))
    assert np.all(quiet.variance_ < 0.1 * slip ** 2)
    apart = ResidualNoise()
    apart.observe(np.zeros(3), np.ones(3), np.ones(3))
    apart.observe(np.full(3, 5.0), -np.ones(3), np.full(3, 6.0))  # not where the last step ended: no pair
    assert apart.pairs_ == 0 and np.all(apart.variance_ == 0.0)


def test_noisy_readings_narrow_the_margin_to_one_readings_noise(course):
    """A step checked from a measured pose strays by its slip and that reading's noise; the measured steps hold
    two readings' noise, which the pooled estimate took for slip."""
    params, rng = course.gait, np.random.default_rng(5)
    told, untold = StepGuard(course, sigmas=1.75), StepGuard(course, sigmas=1.75, noise=False)
    noise = np.array([0.01, 0.01, 0.05])
    true = np.array([5.0, 5.0, 0.0])
    reading = true + rng.normal(0.0, noise)
    for _ in range(300):
        forward, turn = params.nominal_step(gait.HS)
        true = gait.apply_step(true, forward, 0.0, turn)  # no slip at all
        after = true + rng.normal(0.0, noise)
        for guard in (told, untold):
            guard.observe(reading, gait.HS, after)
        reading = after
    assert 0.5 * noise[2] ** 2 < told.noise_variance_[2] < 1.1 * noise[2] ** 2  # a lower bound of it
    assert told.std_after(0) < 0.9 * untold.std_after(0)
    assert told.std_after(0) > params.half_diagonal * 0.5 * noise[2]  # one reading's noise is still kept


@pytest.mark.parametrize("name", ["directional", "per_gait", "noise"])
def test_the_new_guard_settings_are_bools(name):
    assert getattr(GuardConfig(), name) is True
    with pytest.raises(ValueError, match=name):
        GuardConfig(**{name: 1})

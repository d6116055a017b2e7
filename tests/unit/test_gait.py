"""Mode codes, name/code helpers and the nominal step kinematics."""

import math

import numpy as np
import pytest

from shared import gait


def test_mode_codes_match_the_paper():
    assert [gait.mode_code(name) for name in ("HS", "HR", "HF", "LS", "LF", "LR")] == [1, 2, 3, 4, 5, 6]
    assert gait.mode_code("HELP") == gait.mode_code("-1") == -1
    assert all(gait.mode_code(gait.mode_name(code)) == code for code in gait.MODE_NAMES)
    assert gait.mode_code("ls") == 4


@pytest.mark.parametrize("bad", ["XX", 7, 0, 2.0, True, None])
def test_unknown_modes_are_rejected(bad):
    with pytest.raises(ValueError, match="unknown mode"):
        gait.mode_code(bad) if isinstance(bad, str) else gait.mode_name(bad)


def test_height_and_turn_of_each_mode():
    assert [gait.is_low(c) for c in gait.WALK_MODES] == [False, False, False, True, True, True]
    assert [gait.turn_of(c) for c in gait.WALK_MODES] == [0, -1, 1, 0, 1, -1]
    assert gait.turn_of(gait.HELP) == 0
    for code in gait.WALK_MODES:
        assert gait.walk_mode(gait.height_of(code), gait.turn_of(code)) == code
    with pytest.raises(ValueError, match="no gait height"):
        gait.height_of(gait.HELP)


def test_nearest_modes_keep_the_height_then_turn_the_least():
    assert gait.nearest_modes(gait.HS) == [gait.HR, gait.HF, gait.LS, gait.LF, gait.LR]
    assert gait.nearest_modes(gait.HR) == [gait.HS, gait.HF, gait.LR, gait.LS, gait.LF]
    assert gait.nearest_modes(gait.LF) == [gait.LS, gait.LR, gait.HF, gait.HS, gait.HR]
    for mode in gait.WALK_MODES:
        assert sorted(gait.nearest_modes(mode) + [mode]) == sorted(gait.WALK_MODES)
    with pytest.raises(ValueError):
        gait.nearest_modes(gait.HELP)


def test_wrap_angle_range():
    angles = gait.wrap_angle(np.array([-3 * math.pi, -math.pi, 0.0, math.pi, 7.0]))
    assert np.all(angles >= -math.pi) and np.all(angles < math.pi)
    np.testing.assert_allclose(angles, [-math.pi, -math.pi, 0.0, -math.pi, 7.0 - 2 * math.pi])


def test_nominal_steps():
    params = gait.GaitParams()
    straight = gait.nominal_pose([0.0, 0.0, 0.0], gait.HS, params)
    np.testing.assert_allclose(straight, [params.step_length, 0.0, 0.0])
    low = gait.nominal_pose([0.0, 0.0, math.pi / 2], gait.LS, params)
    np.testing.assert_allclose(low, [0.0, params.step_length * params.low_stride_scale, math.pi / 2], atol=1e-12)
    left = gait.nominal_pose([0.0, 0.0, 0.0], gait.HF, params)
    right = gait.nominal_pose([0.0, 0.0, 0.0], gait.HR, params)
    assert left[2] == pytest.approx(params.turn_angle) and right[2] == pytest.approx(-params.turn_angle)
    assert np.hypot(*left[:2]) == pytest.approx(params.turn_advance)
    assert left[1] > 0 > right[1]
    np.testing.assert_allclose(gait.nominal_pose([1.0, 2.0, 0.3], gait.HELP, params), [1.0, 2.0, 0.3])


def test_apply_step_is_vectorised():
    poses = np.array([[0.0, 0.0, 0.0], [1.0, 1.0, math.pi / 2]])
    out = gait.apply_step(poses, np.array([0.1, 0.2]), 0.0, np.array([0.0, 0.0]))
    np.testing.assert_allclose(out, [[0.1, 0.0, 0.0], [1.0, 1.2, math.pi / 2]], atol=1e-12)


def test_gait_params_validate():
    with pytest.raises(ValueError, match="step_length"):
        gait.GaitParams(step_length=-0.1)
    with pytest.raises(ValueError, match="slip_heading_std"):
        gait.GaitParams(slip_heading_std=float("nan"))
    assert gait.GaitParams().half_diagonal == pytest.approx(0.5 * math.hypot(0.36, 0.33))

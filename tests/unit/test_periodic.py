"""shared.periodic, the one home of angle wrapping: every wrap lands in [low, high) (also for values a rounding
error below low), its forms agree, and the numba kernels' compiled nearest image equals ``min_image``."""

import numpy as np
import pytest
from scipy.stats import circmean, circstd

from shared.filter.kernels import NUMBA_AVAILABLE, _nb_log_kernels
from shared.periodic import circular_moments, min_image, period_table, wrap, wrap_angle, wrap_dims

EPS = 1e-12
#: −3π, −π, −π ± ε, 0, π ± ε, π, 3π, the neighbours of ±π in floating point, and random angles up to ±5π
ANGLES = np.concatenate([
    [-3 * np.pi, -np.pi, -np.pi - EPS, -np.pi + EPS, 0.0, np.pi - EPS, np.pi + EPS, np.pi, 3 * np.pi,
     np.nextafter(-np.pi, -4.0), np.nextafter(-np.pi, 0.0), np.nextafter(np.pi, 0.0), np.nextafter(np.pi, 4.0)],
    np.random.default_rng(27).uniform(-5 * np.pi, 5 * np.pi, 200),
])
TWO_PI = np.array([2 * np.pi])


def test_wrap_angle_lands_in_minus_pi_to_pi_and_keeps_the_angle():
    wrapped = wrap_angle(ANGLES)
    assert np.all((-np.pi <= wrapped) & (wrapped < np.pi))
    assert np.allclose(np.cos(wrapped), np.cos(ANGLES)) and np.allclose(np.sin(wrapped), np.sin(ANGLES))
    assert wrap_angle(np.nextafter(-np.pi, -4.0)) == -np.pi  # a bare (x + π) % 2π − π gives +π here
    assert wrap_angle(np.pi) == -np.pi and wrap_angle(3 * np.pi) == -np.pi
    assert isinstance(wrap_angle(0.5), float) and wrap_angle([0.5, 7.0]).shape == (2,)


def test_every_form_of_the_wrap_agrees_bit_for_bit():
    X = np.stack([ANGLES, ANGLES, ANGLES], axis=1)
    periods, lows = period_table({2: (-np.pi, np.pi)}, n_dims=3)
    by_table = wrap(X, periods, lows)
    assert np.array_equal(by_table[:, :2], X[:, :2])  # non-periodic dims untouched
    assert np.array_equal(by_table[:, 2], wrap_angle(ANGLES))
    assert np.array_equal(wrap_dims(X, {2: (-np.pi, np.pi)}), by_table)


def test_min_image_is_the_nearest_image():
    diff = min_image(ANGLES.copy()[:, None], TWO_PI)[:, 0]
    assert np.all(np.abs(diff) <= np.pi + 1e-14)  # up to one rounding of d − kP
    assert np.allclose(np.cos(diff), np.cos(ANGLES)) and np.allclose(np.sin(diff), np.sin(ANGLES))


@pytest.mark.skipif(not NUMBA_AVAILABLE, reason="numba is not installed")
@pytest.mark.parametrize("images", [0, 1])
def test_numba_kernel_nearest_image_equals_min_image(images):
    """The compiled kernel's periodic distance (its twin of min_image) gives min_image's value at ±π and beyond
    (up to 3π, the kernel's inputs are wrapped so differ by less than one period)."""
    diffs = ANGLES[np.abs(ANGLES) <= 3 * np.pi]
    inv_h = np.array([2.0])
    out = np.empty(diffs.size)
    _nb_log_kernels(np.zeros(1), np.ascontiguousarray(-diffs[None, :]), 0, diffs.size, inv_h, TWO_PI,
                    np.array([images], dtype=np.int64), out)
    nearest = min_image(diffs.copy()[:, None], TWO_PI)[:, 0]
    expected = -0.5 * inv_h[0] ** 2 * nearest**2
    if images:
        shifted = nearest[:, None] + np.array([-1.0, 1.0]) * TWO_PI
        expected += np.log1p(np.exp(-0.5 * (shifted**2 - nearest[:, None] ** 2) * inv_h[0] ** 2).sum(axis=1))
    np.testing.assert_allclose(out, expected, rtol=1e-12, atol=1e-12)


def test_circular_moments_agree_with_scipys_on_any_period_and_across_the_seam():
    rng = np.random.default_rng(3)
    for low, period in ((-np.pi, 2 * np.pi), (0.0, 1.0), (-5.0, 3.0)):
        values = low + np.mod(low + period - 0.05 * period + 0.1 * period * rng.standard_normal(200) - low, period)
        mean, std = circular_moments(values, low, period)
        assert mean == pytest.approx(circmean(values, high=low + period, low=low), abs=1e-9)
        assert std == pytest.approx(circstd(values, high=low + period, low=low), rel=1e-9)
        assert low <= mean < low + period
        weights = np.full(len(values), 1.0 / len(values))
        assert circular_moments(values, low, period, weights) == pytest.approx((mean, std), abs=1e-12)

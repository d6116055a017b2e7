"""Angle wrapping: every wrap lands in [low, high), also for values a rounding error below low."""

import numpy as np

from shared import gait
from shared.filter.periodic import wrap

BELOW_MINUS_PI = np.nextafter(-np.pi, -4.0)  # −π − ε: (x + π) % 2π rounds up to 2π, so a bare % wrap gives +π


def test_wrap_angle_never_returns_pi():
    for angle in (BELOW_MINUS_PI, -np.pi, np.pi, 3 * np.pi, -3 * np.pi):
        assert -np.pi <= gait.wrap_angle(angle) < np.pi
    assert gait.wrap_angle(BELOW_MINUS_PI) == -np.pi


def test_filter_wrap_never_returns_high():
    X = np.array([[0.0, 0.0, BELOW_MINUS_PI], [0.0, 0.0, np.pi]])
    wrapped = wrap(X, np.array([0.0, 0.0, 2 * np.pi]), np.array([0.0, 0.0, -np.pi]))
    assert np.all(wrapped[:, 2] == -np.pi)

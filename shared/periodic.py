"""Periodic dimensions (angles): the one home of wrapping and nearest images, used by every module that wraps.

    from shared.periodic import period_table, wrap, wrap_dims, wrap_angle, min_image
    periods, lows = period_table({2: (-np.pi, np.pi)}, n_dims=3)   # (d,) each; period 0 = not periodic
    X = wrap(X, periods, lows)                                       # periodic dims into [low, low + period)
    X = wrap_dims(X, {2: (-np.pi, np.pi)})                           # the same from a {dim: (low, high)} map
    theta = wrap_angle(theta)                                        # radians into [−π, π)
    diff = min_image(X_next - X, periods)                            # differences to their nearest image
    mean, std = circular_moments(theta, low=-np.pi, period=2 * np.pi, weights=w)   # on one periodic dim

A wrap always lands in [low, high): ``np.mod`` of a value a rounding error below ``low`` rounds up to the period,
which is mapped to ``low``. The numba kernels (shared/filter/kernels.py) keep a compiled twin of ``min_image``,
tested equal to it (tests/unit/test_periodic.py).
"""

from __future__ import annotations

import math

import numpy as np


def period_table(periodic, n_dims: int) -> tuple[np.ndarray, np.ndarray]:
    """(periods, lows), each (d,): period and lower bound of every dimension; period 0 = not periodic."""
    periods, lows = np.zeros(n_dims), np.zeros(n_dims)
    for dim, (low, high) in (periodic or {}).items():
        periods[int(dim)], lows[int(dim)] = high - low, low
    return periods, lows


def wrap(X: np.ndarray, periods: np.ndarray, lows: np.ndarray) -> np.ndarray:
    """X with its periodic dims (period > 0) wrapped into [low, low + period); a copy when any dim is periodic."""
    dims = np.flatnonzero(periods > 0)
    if dims.size:
        X = X.copy()
        shifted = np.mod(X[..., dims] - lows[dims], periods[dims])
        X[..., dims] = lows[dims] + np.where(shifted >= periods[dims], 0.0, shifted)  # np.mod rounds low − ε up
    return X


def wrap_dims(X, periodic) -> np.ndarray:
    """A float copy of X (..., d) with each dim of ``periodic`` ``{dim: (low, high)}`` wrapped into [low, high)."""
    X = np.array(X, dtype=float, copy=True)
    return wrap(X, *period_table(periodic, X.shape[-1]))


def wrap_angle(angle):
    """Angle(s) in radians wrapped into [−π, π); a scalar for a scalar."""
    shifted = (np.asarray(angle, dtype=float) + math.pi) % (2.0 * math.pi)
    return (np.where(shifted >= 2.0 * math.pi, 0.0, shifted) - math.pi)[()]


def min_image(diff: np.ndarray, periods: np.ndarray) -> np.ndarray:
    """Differences on periodic dims mapped to their nearest image, in place."""
    dims = np.flatnonzero(periods > 0)
    if dims.size:
        diff[..., dims] -= periods[dims] * np.floor(diff[..., dims] / periods[dims] + 0.5)
    return diff


def circular_moments(values: np.ndarray, low: float, period: float, weights: np.ndarray | None = None
                     ) -> tuple[float, float]:
    """Circular mean, in [low, low + period), and circular standard deviation of ``values`` on a periodic dim
    (weighted by ``weights`` summing to 1, or equally); the std is ``sqrt(-2 ln R)`` scaled to the period."""
    angle = 2.0 * np.pi * (np.asarray(values, dtype=float) - low) / period
    if weights is None:
        c, s = float(np.cos(angle).mean()), float(np.sin(angle).mean())
    else:
        c, s = float(weights @ np.cos(angle)), float(weights @ np.sin(angle))
    mean = low + float(np.mod(np.arctan2(s, c), 2.0 * np.pi)) * period / (2.0 * np.pi)
    std = math.sqrt(-2.0 * math.log(min(max(math.hypot(c, s), 1e-300), 1.0))) * period / (2.0 * np.pi)
    return mean, std

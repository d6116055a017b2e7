"""Periodic dimensions (angles) of the filter's states: the period table, wrapping and nearest images.

    from shared.filter.periodic import period_table, wrap, min_image
    periods, lows = period_table({2: (-np.pi, np.pi)}, n_dims=3)   # (d,) each; period 0 = not periodic
    X = wrap(X, periods, lows)                                       # periodic dims into [low, low + period)
    diff = min_image(X_next - X, periods)                            # differences to their nearest image
"""

from __future__ import annotations

import numpy as np


def period_table(periodic, n_dims: int) -> tuple[np.ndarray, np.ndarray]:
    """(periods, lows), each (d,): period and lower bound of every dimension; period 0 = not periodic."""
    periods, lows = np.zeros(n_dims), np.zeros(n_dims)
    for dim, (low, high) in (periodic or {}).items():
        periods[int(dim)], lows[int(dim)] = high - low, low
    return periods, lows


def wrap(X: np.ndarray, periods: np.ndarray, lows: np.ndarray) -> np.ndarray:
    """X with its periodic dims wrapped into [low, low + period)."""
    dims = np.flatnonzero(periods > 0)
    if dims.size:
        X = X.copy()
        shifted = np.mod(X[..., dims] - lows[dims], periods[dims])
        X[..., dims] = lows[dims] + np.where(shifted >= periods[dims], 0.0, shifted)  # np.mod rounds low − ε up
    return X


def min_image(diff: np.ndarray, periods: np.ndarray) -> np.ndarray:
    """Differences on periodic dims mapped to their nearest image, in place."""
    dims = np.flatnonzero(periods > 0)
    if dims.size:
        diff[..., dims] -= periods[dims] * np.floor(diff[..., dims] / periods[dims] + 0.5)
    return diff

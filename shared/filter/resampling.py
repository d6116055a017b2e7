"""Low-variance (systematic) resampling, Algorithm 2 of the paper: N indices from one uniform draw.

    from shared.filter import resampling
    keep = resampling.low_variance_resample(weights, rng)     # (N,) indices of the particles to keep
    keep = resampling.low_variance_indices(weights, u0)       # the same for a given offset u0 ∈ [0, 1/N)
"""

from __future__ import annotations

import numpy as np


def low_variance_indices(weights, u0: float) -> np.ndarray:
    """Algorithm 2 with a given offset ``u0 ∈ [0, 1/N)``: index l chosen for each pointer u_j = u0 + j/N.

    Pointer j picks the first l whose cumulative weight reaches u_j (Algorithm 2's ``while u_j > c_l``).
    """
    w = np.asarray(weights, dtype=float)
    n = w.size
    if w.ndim != 1 or n == 0 or not np.all(np.isfinite(w)) or np.any(w < 0) or w.sum() <= 0:
        raise ValueError("weights must be a non-empty 1-D array of finite non-negative numbers with a positive sum")
    if not 0.0 <= u0 < 1.0 / n:
        raise ValueError(f"u0 must lie in [0, 1/N) = [0, {1.0 / n}), got {u0}")
    cumulative = np.cumsum(w / w.sum())
    pointers = u0 + np.arange(n) / n
    return np.minimum(np.searchsorted(cumulative, pointers, side="left"), n - 1)


def low_variance_resample(weights, rng: np.random.Generator) -> np.ndarray:
    """Low-variance (systematic) resampling, Algorithm 2: N indices from one uniform draw."""
    n = np.asarray(weights).size
    return low_variance_indices(weights, rng.random() / max(n, 1))

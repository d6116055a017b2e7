"""How well the demonstrations cover a pose: the fail-safe of the Bayesian policy.

    from shared.coverage import DemonstrationCoverage
    coverage = DemonstrationCoverage(bandwidth=(0.04, 0.04, 0.07), periodic={2: (-pi, pi)}).fit(pairs)
    coverage.distance(poses)          # (n,) distance to the nearest demonstrated pose, in kernel widths
    coverage.threshold_               # how far from the others a demonstration may go (held-out estimate)
    coverage.uncovered(r, previous_r) # the rule: call for help (``scale=1.5``: 1.5 times as far out)
    coverage.longest_                 # steps of the longest demonstration (the duration rule's limit)

A data-driven policy only knows what the demonstrations show; where none went, its decisions are guesses, and
the guesses that end in collisions are made there. The distance of a pose to the nearest demonstrated pose is
measured in kernel widths of the mode model (each axis divided by its width, periodic axes at their nearest
image). Its threshold is learned from held-out demonstration steps: each demonstration in turn is held out and
its poses' distances to the other demonstrations are taken, over the poses past the first ``start_steps`` of each
demonstration (demonstrations start apart by design: the start region is wide, the route narrow). Each held-out
demonstration gives its farthest distance; the threshold is the end of their range, estimated from the n
demonstrations as ``max · (n + 1) / n`` (the unbiased estimate of the end of a uniform range from n draws): the
largest of n held-out values understates how far the next run may go, by most when n is small. A single
demonstration has nothing to hold out: its threshold is ``SINGLE_DEMONSTRATION_THRESHOLD`` kernel widths, where a
kernel's density has fallen below 1.2 % of its peak (the model has no data there). Identical demonstrations (the
same seed recorded twice) count as one, held out together; a threshold of 0 (every held-out pose on another
demonstration's) is refused: that policy would call for help at its first step off the demonstrated poses.

The rule, from the first step: the robot is farther from every demonstrated pose than the threshold, and its
last step took it farther still. Then the policy calls for help rather than act. A start outside the
demonstrations' is no reason on its own (the robot may be heading back to them); moving farther away is.

The demonstrations also say how long the task takes: ``longest_`` is the step count of the longest held-out
demonstration. A policy whose episode has run that long without ending has done something no demonstration did
in time (on a task judged by how soon it ends, it is about to fail by acting): the Bayesian policy's duration
rule (``BayesConfig.duration_help``, on a robot without a map) calls for help there.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping, Sequence

import numpy as np
from scipy.spatial import cKDTree

from shared.periodic import min_image, wrap

#: poses compared per block when measuring distances (bounds the memory of the distance matrix)
_BLOCK = 256
#: the threshold, in kernel widths, when one demonstration is all there is
SINGLE_DEMONSTRATION_THRESHOLD = 3.0


class DemonstrationCoverage:
    """Nearest-demonstrated-pose distances and the held-out threshold (scikit-learn style: ``fit`` learns)."""

    def __init__(self, bandwidth: Sequence[float], periodic: Mapping[int, tuple[float, float]] | None = None,
                 start_steps: int = 8):
        self.bandwidth = bandwidth
        self.periodic = periodic
        self.start_steps = start_steps

    def _check(self) -> tuple[np.ndarray, np.ndarray]:
        h = np.asarray(self.bandwidth, dtype=float).reshape(-1)
        if h.size == 0 or not np.all(np.isfinite(h) & (h > 0)):
            raise ValueError(f"bandwidth must be positive finite widths, one per state dimension, got {self.bandwidth!r}")
        periods = np.zeros(h.size)
        for dim, (low, high) in (self.periodic or {}).items():
            if not 0 <= int(dim) < h.size or not high > low:
                raise ValueError(f"periodic dimension {dim}: ({low}, {high}) is not a period of a state dimension")
            periods[int(dim)] = high - low
        if isinstance(self.start_steps, bool) or not isinstance(self.start_steps, (int, np.integer)) or self.start_steps < 0:
            raise ValueError(f"start_steps must be a non-negative integer, got {self.start_steps!r}")
        return h, periods

    def fit(self, demonstrations, held_out: int | None = None) -> DemonstrationCoverage:
        """Learn from ``[(Z (n, d), C (n,)), ...]``: the measured poses (NaN rows are skipped) and the threshold.
        ``held_out``: only the first ``held_out`` demonstrations are held out for the threshold (None: all); the
        rest are covered poses only. An operator's takeover segment is such a pair: it starts where the policy had
        already left the demonstrations, so held out it would measure the policy's excursion, not how far the
        operator's runs stray from each other."""
        h, periods = self._check()
        if held_out is not None and (isinstance(held_out, bool) or not isinstance(held_out, (int, np.integer))
                                     or not 1 <= held_out <= len(demonstrations)):
            raise ValueError(f"held_out must be None or a count in 1..{len(demonstrations)}, got {held_out!r}")
        poses, owners, steps = [], [], []
        for i, (Z, _) in enumerate(demonstrations):
            Z = np.asarray(Z, dtype=float).reshape(len(Z), -1)
            if Z.shape[1] != h.size:
                raise ValueError(f"demonstration {i} has {Z.shape[1]} state dimensions, bandwidth has {h.size}")
            measured = ~np.isnan(Z).any(axis=1)
            poses.append(Z[measured])
            owners.append(np.full(int(measured.sum()), i))
            steps.append(np.flatnonzero(measured))
        if not poses:
            raise ValueError("coverage needs at least one demonstration")
        self.bandwidth_, self.periods_ = h, periods
        self.poses_ = np.concatenate(poses)
        # identical demonstrations (a seed recorded twice) are one: held out against its twin, a demonstration
        # would be at distance 0 from the others, and so would the threshold
        group_of: dict[bytes, int] = {}
        groups = np.array([group_of.setdefault(np.ascontiguousarray(Z).tobytes(), len(group_of)) for Z in poses])
        owner, step = groups[np.concatenate(owners)], np.concatenate(steps)
        reference = (step >= self.start_steps)
        if held_out is not None:
            reference &= np.concatenate(owners) < held_out
        self.longest_ = max(len(Z) for Z, _ in demonstrations[:held_out])
        if len(group_of) == 1:
            self.threshold_ = SINGLE_DEMONSTRATION_THRESHOLD
            return self
        farthest = []
        for i in range(len(group_of)):
            rows = np.flatnonzero((owner == i) & reference)
            if rows.size:
                farthest.append(float(self._nearest(self.poses_[rows], self.poses_[owner != i]).max()))
        if not farthest:
            raise ValueError(f"no demonstration is longer than start_steps={self.start_steps}: nothing to hold out")
        self.threshold_ = max(farthest) * (len(farthest) + 1) / len(farthest)
        if not (np.isfinite(self.threshold_) and self.threshold_ > 0):
            raise ValueError(f"the coverage threshold is {self.threshold_:g} kernel widths: every held-out "
                             "demonstration's poses past its start lie on another demonstration's, so the policy "
                             "would call for help at its first step off them; record distinct demonstrations")
        return self

    def _nearest(self, X: np.ndarray, P: np.ndarray) -> np.ndarray:
        nearest = np.empty(len(X))
        for start in range(0, len(X), _BLOCK):
            diff = X[start:start + _BLOCK, None, :] - P[None, :, :]
            min_image(diff, self.periods_)
            nearest[start:start + _BLOCK] = np.sqrt(np.min(np.sum((diff / self.bandwidth_) ** 2, axis=2), axis=1))
        return nearest

    def _in_widths(self, X: np.ndarray) -> np.ndarray:
        """Poses (n, d) in kernel widths, periodic axes wrapped onto [0, period / width)."""
        box = self.periods_ / self.bandwidth_
        return wrap(X / self.bandwidth_, box, np.zeros_like(box))

    @functools.cached_property
    def _tree(self) -> cKDTree:
        """The demonstrated poses in kernel widths on the torus of the periodic axes: a query costs O(log n)."""
        return cKDTree(self._in_widths(self.poses_), boxsize=self.periods_ / self.bandwidth_)

    def distance(self, X) -> np.ndarray:
        """(n,) distance of each pose (n, d) to the nearest demonstrated pose, in kernel widths."""
        if not hasattr(self, "poses_"):
            raise ValueError("call fit(demonstrations) before distance()")
        X = np.asarray(X, dtype=float)
        X = X.reshape(1, -1) if X.ndim == 1 else X
        if X.ndim != 2 or X.shape[1] != self.poses_.shape[1] or not np.all(np.isfinite(X)):
            raise ValueError(f"poses must be finite and shaped (n, {self.poses_.shape[1]}), got {np.shape(X)}")
        return self._tree.query(self._in_widths(X))[0]

    def uncovered(self, distance: float, previous: float | None, scale: float = 1.0) -> bool:
        """The rule (module docstring): beyond ``scale`` times the threshold, and moving away."""
        return distance > scale * self.threshold_ and previous is not None and distance > previous

    # ------------------------------------------------------------------ serialisation (no pickle)
    def to_dict(self) -> dict:
        if not hasattr(self, "poses_"):
            raise ValueError("only a fitted coverage can be serialised")
        return {
            "bandwidth": self.bandwidth_.tolist(),
            "periodic": [[int(d), -self.periods_[d] / 2, self.periods_[d] / 2] for d in np.flatnonzero(self.periods_)],
            "start_steps": int(self.start_steps),
            "poses": self.poses_.astype("<f8").tobytes(),
            "threshold": self.threshold_,
            "longest": self.longest_,
        }

    @classmethod
    def from_dict(cls, data) -> DemonstrationCoverage:
        """A fitted coverage from ``to_dict``'s form; ValueError naming what is malformed."""
        fields = {"bandwidth", "periodic", "start_steps", "poses", "threshold"}
        if not isinstance(data, Mapping) or set(data) - {"longest"} != fields:
            raise ValueError("coverage must be a map of bandwidth, periodic, start_steps, poses, threshold and "
                             "(from #28 on) longest")
        periodic = {}
        for item in data["periodic"] if isinstance(data["periodic"], list) else [None]:
            if not isinstance(item, list) or len(item) != 3 or not all(isinstance(v, (int, float)) for v in item):
                raise ValueError(f"coverage periodic entries must be [dim, low, high], got {item!r}")
            periodic[int(item[0])] = (float(item[1]), float(item[2]))
        coverage = cls(data["bandwidth"], periodic or None, data["start_steps"])
        h, periods = coverage._check()
        raw, threshold = data["poses"], data["threshold"]
        if not isinstance(raw, bytes) or len(raw) % (8 * h.size) or not raw:
            raise ValueError(f"coverage poses must be the bytes of an (n, {h.size}) float64 array")
        poses = np.frombuffer(raw, dtype="<f8").reshape(-1, h.size).copy()
        if not np.all(np.isfinite(poses)):
            raise ValueError("coverage poses contain NaN or inf")
        if isinstance(threshold, bool) or not isinstance(threshold, (int, float)) or not np.isfinite(threshold) \
                or threshold < 0:
            raise ValueError(f"coverage threshold must be a non-negative number, got {threshold!r}")
        longest = data.get("longest")  # a coverage serialised before #28 knows no duration: the rule is off
        if longest is not None and (isinstance(longest, bool) or not isinstance(longest, int) or longest < 1):
            raise ValueError(f"coverage longest must be a positive step count, got {longest!r}")
        coverage.bandwidth_, coverage.periods_, coverage.poses_ = h, periods, poses
        coverage.threshold_, coverage.longest_ = float(threshold), longest
        return coverage

"""The paper's supervised baselines (§5.2), state -> next mode with a −1 "call for help" rule, and behaviour
cloning with memory, (state, previous mode) -> next mode, the baseline a practitioner would try today.

    from shared.baselines import BCPolicy, GMMPolicy, KNNPolicy, HEXAPOD_PERIODIC
    knn = KNNPolicy(n_neighbors=1, periodic=HEXAPOD_PERIODIC).fit([(Z, C), ...])   # Z (n, d) states, C (n,) modes
    knn.predict(X)                                        # (n,) mode codes, −1 where no demo pose is near
    gmm = GMMPolicy(max_components=10, random_state=0).fit([(Z, C), ...])
    gmm.predict_proba(X)                                  # (n, K) posteriors, columns in gmm.classes_
    bc = BCPolicy(random_state=0).fit([(Z, C), ...])
    bc.predict(X, previous)                               # (n,) mode codes, never −1; previous: C[t-1] of each

All learn from the same pairs as the Bayesian mode model: pose ``Z[t]`` -> commanded mode ``C[t]``, decided
after ``C[t-1]`` (see shared/models.py). KNN and GMM see only the current pose; BC also the previous command,
the one piece of history a behaviour-cloning policy usually gets. Unlike the particle filter none of them
tracks a belief.

Dimensions: the state has the dimension d of the data a baseline is fitted on (the hexapod's pose (x, y, θ):
d = 3; a Gymnasium env's observation: its length). ``periodic`` ``{dim: (low, high)}`` names the dimensions that
are angles (the model's own ``periodic``; the hexapod's heading θ on [−π, π): ``HEXAPOD_PERIODIC``; None: none).
KNN and BC embed a periodic dimension of period P as (cos φ, sin φ), φ = 2π x / P (see KNNPolicy); GMM fits each
mode's values of it unwrapped around that mode's circular mean (see GMMPolicy). A serialised baseline of version
1 (before d and ``periodic`` were read from the data) is the hexapod's: d = 3 with θ periodic.

No pickle: ``policy.to_dict()`` / ``Policy.from_dict(d)`` give and take plain msgpack-able dicts, validated on
the way in, so the fitted baselines travel with the model (shared/bundle.py).
"""

from __future__ import annotations

import math
from contextlib import contextmanager
from typing import TYPE_CHECKING

import numpy as np
from scipy.special import expit, logsumexp, softmax

from shared.gait import HELP, HS, WALK_MODES
from shared.periodic import wrap

if TYPE_CHECKING:
    from sklearn.mixture import GaussianMixture

# scikit-learn is imported where a baseline is fitted or rebuilt from its data, not with this module: it is the
# largest part of the policy service's import time (bench/import_time.py), and nothing else here needs it.

#: the hexapod's periodic dimension, its heading θ on [−π, π) (the "hexapod" training preset's ``periodic``)
HEXAPOD_PERIODIC = {2: (-math.pi, math.pi)}


def _pairs(demonstrations, initial_mode: int = HS) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Stack ``[(Z (n, d), C (n,)), ...]`` into states (N, d), their commanded modes (N,) and the mode commanded
    before each (N,; ``initial_mode`` for each demonstration's C[-1]). A NaN row of Z (a step without
    measurement) gives no sample, but its mode is still the previous mode of the next row. d is the first
    demonstration's; every other must have it too."""
    if demonstrations is None or len(demonstrations) == 0:
        raise ValueError("need at least one demonstration (Z (n, d), C (n,))")
    poses, modes, previous = [], [], []
    n_dims = None
    for i, demo in enumerate(demonstrations):
        if len(demo) != 2:
            raise ValueError(f"demonstration {i} must be a pair (poses, modes)")
        Z, C = np.asarray(demo[0], dtype=float), np.asarray(demo[1])
        if Z.ndim != 2 or Z.shape[1] < 1 or C.shape != (len(Z),) or Z.shape[1] != (n_dims or Z.shape[1]):
            expected = "d" if n_dims is None else n_dims
            raise ValueError(f"demonstration {i}: expected states (n, {expected}) and modes (n,), got {Z.shape} and "
                             f"{C.shape}")
        n_dims = Z.shape[1]
        if np.any(np.isinf(Z)):
            raise ValueError(f"demonstration {i}: poses contain inf")
        if C.size and not np.all(C == np.round(C)):
            raise ValueError(f"demonstration {i}: modes must be integer codes")
        C = C.astype(int)
        measured = ~np.isnan(Z).any(axis=1)
        poses.append(Z[measured])
        modes.append(C[measured])
        previous.append(np.concatenate([[initial_mode], C[:-1]])[measured])
    X, y, before = np.concatenate(poses), np.concatenate(modes), np.concatenate(previous)
    if len(X) == 0:
        raise ValueError("demonstrations hold no measured pose")
    if np.any(y == HELP):
        raise ValueError(f"mode {HELP} is the 'call for help' output and cannot be a training label")
    return X, y, before


def _check_X(X, n_dims: int) -> np.ndarray:
    X = np.asarray(X, dtype=float)
    if X.ndim == 1 and X.shape == (n_dims,):
        X = X[None, :]
    if X.ndim != 2 or X.shape[1] != n_dims:
        raise ValueError(f"X must have shape (n, {n_dims}), the states the policy was fitted on, got {np.shape(X)}")
    if not np.all(np.isfinite(X)):
        raise ValueError("X contains NaN or inf")
    return X


def _check_periodic(periodic, n_dims: int | None = None) -> dict[int, tuple[float, float]]:
    """``periodic`` as ``{dim: (low, high)}`` sorted by dim ({} for None); ValueError naming what is wrong."""
    if periodic is None:
        return {}
    if not hasattr(periodic, "items"):
        raise ValueError(f"periodic must be None or a mapping {{dim: (low, high)}}, got {periodic!r}")
    checked = {}
    for dim, bounds in periodic.items():
        if not _is_int(dim) or dim < 0 or (n_dims is not None and dim >= n_dims):
            raise ValueError(f"periodic dimension {dim!r} is no dimension of the {n_dims or 'd'}-dimensional state")
        low, high = (float(v) for v in bounds)
        if not (math.isfinite(low) and math.isfinite(high) and low < high):
            raise ValueError(f"periodic dimension {dim} needs finite bounds low < high, got {bounds!r}")
        checked[int(dim)] = (low, high)
    return dict(sorted(checked.items()))


def _periodic_list(periodic: dict) -> list:
    return [[int(d), float(lo), float(hi)] for d, (lo, hi) in sorted(periodic.items())]


def _phase(values: np.ndarray, bounds: tuple[float, float]) -> np.ndarray:
    """A periodic dimension's values as angles (radians, period 2π): φ = 2π x / P."""
    return values * (2.0 * math.pi / (bounds[1] - bounds[0]))


def _circular_mean(phase: np.ndarray) -> float:
    return float(np.arctan2(np.sin(phase).mean(), np.cos(phase).mean()))


def _embed(X: np.ndarray, periodic: dict, scale: np.ndarray | None = None) -> np.ndarray:
    """The features of states X (n, d): each dimension in order, a periodic one as (cos φ, sin φ); each divided by
    its dimension's ``scale`` when given."""
    s = np.ones(X.shape[1]) if scale is None else scale
    columns = []
    for dim in range(X.shape[1]):
        if dim in periodic:
            phase = _phase(X[:, dim], periodic[dim])
            columns += [np.cos(phase) / s[dim], np.sin(phase) / s[dim]]
        else:
            columns.append(X[:, dim] / s[dim])
    return np.column_stack(columns)


class KNNPolicy:
    """k-nearest-neighbour mode classifier with a weighted ℓ2 metric and a distance cut-off.

    Metric (the hexapod's (x, y, θ)): ``d² = (Δx/s_x)² + (Δy/s_y)² + (chord(Δθ)/s_θ)²`` where ``chord(Δθ) =
    |e^{iθ₁} − e^{iθ₂}| = 2 sin(|Δθ|/2)`` — θ enters as the point (cos θ, sin θ), so −π and π are the same
    heading and small heading differences count as the wrapped difference Δθ itself. Every dimension of a
    d-dimensional state counts the same way: a linear one by its difference, a periodic one by its chord.

    Parameters
    ----------
    n_neighbors : int
        Neighbours voting (majority; ties go to the smaller mode code).
    feature_scale : "std" | None | (s_1, ..., s_d)
        "std": the training set's standard deviation of each linear dimension and the circular standard deviation
        (``sqrt(-2 ln R̄)``) of each periodic one, so every feature counts in "spreads of the demonstrations";
        None: raw units (metres, radians); d numbers: those divisors as given.
    max_distance : float or None
        Output −1 when the nearest demonstration pose is farther than this (in the scaled units). The paper
        used 1000 in its raw units; the default 1.0 means "more than one data spread away from every
        demonstrated pose" — out of the demonstrated region (with feature_scale=None: 1 m / 1 rad). None:
        never −1.
    periodic : {dim: (low, high)} or None
        The state's periodic dimensions (module docstring); None: none.
    """

    def __init__(self, n_neighbors: int = 1, feature_scale="std", max_distance: float | None = 1.0, periodic=None):
        self.n_neighbors = n_neighbors
        self.feature_scale = feature_scale
        self.max_distance = max_distance
        self.periodic = periodic

    def _resolve_scale(self, X: np.ndarray) -> np.ndarray:
        n_dims = X.shape[1]
        expected = f"'std', None or {n_dims} positive numbers"
        if self.feature_scale is None:
            return np.ones(n_dims)
        if isinstance(self.feature_scale, str):
            if self.feature_scale != "std":
                raise ValueError(f"feature_scale must be {expected}, got {self.feature_scale!r}")
            spread = X.std(axis=0)
            for dim, bounds in self.periodic_.items():
                phase = _phase(X[:, dim], bounds)
                resultant = np.hypot(np.cos(phase).mean(), np.sin(phase).mean())
                spread[dim] = np.sqrt(-2.0 * np.log(max(resultant, 1e-300)))
            return np.where(spread > 1e-12, spread, 1.0)  # a constant feature keeps unit weight
        scale = np.asarray(self.feature_scale, dtype=float)
        if scale.shape != (n_dims,) or not np.all(np.isfinite(scale)) or np.any(scale <= 0):
            raise ValueError(f"feature_scale must be {expected}, got {self.feature_scale!r}")
        return scale

    def _embed(self, X: np.ndarray) -> np.ndarray:
        return _embed(X, self.periodic_, self.scale_)

    def fit(self, demonstrations):
        """Learn from ``[(Z (n, d), C (n,)), ...]``: every state Z[t] labelled with its command C[t]."""
        X, y, _ = _pairs(demonstrations)
        self.periodic_ = _check_periodic(self.periodic, X.shape[1])
        self._check_params(len(X))
        return self._learn(X, y, self._resolve_scale(X))

    def _check_params(self, n_samples: int) -> None:
        if not _is_int(self.n_neighbors) or self.n_neighbors < 1:
            raise ValueError(f"n_neighbors must be a positive integer, got {self.n_neighbors!r}")
        if self.n_neighbors > n_samples:
            raise ValueError(f"n_neighbors={self.n_neighbors} exceeds the {n_samples} training poses")
        if self.max_distance is not None and not (_is_real(self.max_distance) and self.max_distance > 0):
            raise ValueError(f"max_distance must be a positive number or None, got {self.max_distance!r}")

    def _learn(self, X: np.ndarray, y: np.ndarray, scale: np.ndarray):
        self.scale_ = scale
        self.poses_ = X
        self.n_features_in_ = X.shape[1]
        self.classes_, self.labels_ = np.unique(y, return_inverse=True)
        self.n_samples_ = len(X)
        from sklearn.neighbors import NearestNeighbors

        self.index_ = NearestNeighbors(n_neighbors=int(self.n_neighbors)).fit(self._embed(X))
        return self

    def kneighbors(self, X) -> tuple[np.ndarray, np.ndarray]:
        """(distances (n, k), indices (n, k)) of the nearest training poses in the weighted metric."""
        return self.index_.kneighbors(self._embed(_check_X(X, self.n_features_in_)))

    def predict_proba(self, X) -> np.ndarray:
        """Vote shares (n, K) among the k neighbours, columns in ``classes_``."""
        _, idx = self.kneighbors(X)
        return self._vote_shares(idx)

    def _vote_shares(self, idx: np.ndarray) -> np.ndarray:
        votes = np.zeros((len(idx), len(self.classes_)))
        np.add.at(votes, (np.repeat(np.arange(len(idx)), idx.shape[1]), self.labels_[idx].ravel()), 1.0)
        return votes / idx.shape[1]

    def predict(self, X) -> np.ndarray:
        """Majority mode of the k neighbours; −1 where the nearest one is farther than ``max_distance``."""
        dist, idx = self.kneighbors(X)
        out = self.classes_[self._vote_shares(idx).argmax(axis=1)]
        if self.max_distance is not None:
            out = np.where(dist[:, 0] > self.max_distance, HELP, out)
        return out

    def to_dict(self) -> dict:
        """Plain msgpack-able dict (hyper-parameters, scale, training poses and labels); see ``from_dict``."""
        scale = self.feature_scale if self.feature_scale is None or isinstance(self.feature_scale, str) else list(
            map(float, self.feature_scale)
        )
        return {
            "kind": type(self).__name__,
            "version": SERIAL_VERSION,
            "params": {"n_neighbors": int(self.n_neighbors), "feature_scale": scale, "max_distance": self.max_distance,
                       "periodic": _periodic_list(self.periodic_)},
            "scale": self.scale_.tolist(),
            "poses": self.poses_.tolist(),
            "labels": self.classes_[self.labels_].tolist(),
        }

    @classmethod
    def from_dict(cls, data: dict) -> "KNNPolicy":
        """The fitted policy ``to_dict`` described; ValueError naming what is malformed."""
        with _malformed(cls):
            policy = cls(**_params(data, cls))
            poses = np.asarray(data["poses"], dtype=float)
            if poses.ndim != 2 or poses.shape[1] < 1:
                raise ValueError(f"KNNPolicy data: poses must be (n, d), got shape {poses.shape}")
            X = _check_X(poses, poses.shape[1])
            policy.periodic_ = _check_periodic(policy.periodic, X.shape[1])
            y = _mode_codes(data["labels"], "KNNPolicy labels")
            scale = _finite(data["scale"], "KNNPolicy scale")
            if y.shape != (len(X),) or len(X) == 0:
                raise ValueError(f"KNNPolicy data: labels must match the {len(X)} poses (at least one), got {y.shape}")
            if scale.shape != (X.shape[1],) or np.any(scale <= 0):
                raise ValueError(f"KNNPolicy data: scale must be {X.shape[1]} positive numbers, got {scale.tolist()}")
            policy._check_params(len(X))
            policy._resolve_scale(X)  # feature_scale itself must be valid
            return policy._learn(X, y, scale)


#: fewest poses a mode needs for a Gaussian mixture of its own (GMMPolicy)
MIN_MODE_SAMPLES = 2


class GMMPolicy:
    """Gaussian-mixture class-conditional densities, Bayes rule, and a density floor for −1.

    One ``GaussianMixture`` per mode on the state with each periodic dimension unwrapped around the mode's circular
    mean μ_m of it (the hexapod's (x, y, θ − μ_m)), so a mode whose poses straddle ±π is not split in two;
    queries are unwrapped around the same μ_m (``heading_offset_`` (K, number of periodic dimensions)).
    Each mode's component count is the one of 1..max_components (at most its sample count) with the lowest
    AIC (or BIC) — ``criteria_[k][n - 1]`` keeps each candidate's score; class priors are the modes' sample
    shares. A mode commanded at fewer than ``MIN_MODE_SAMPLES`` poses has no mixture (one pose has no covariance
    to estimate): it is not one of ``classes_`` and the policy never commands it (a single demonstration may turn
    left only once). ``min_density`` is only read by ``predict``, so it can be changed without refitting.

    −1 rule. The paper assigns −1 "when the output mode probability is less than 1e-10". A posterior of the
    best mode can never be below 1/K, so we read it as the best mode's joint density
    ``p(x, m̂) = π_m̂ p(x | m̂)`` (per m²·rad) falling below ``min_density``: the pose is unlike any pose of
    the demonstrations.
    """

    def __init__(
        self,
        max_components: int = 10,
        criterion: str = "aic",
        covariance_type: str = "full",
        min_density: float = 1e-10,
        reg_covar: float = 1e-6,
        random_state: int | None = None,
        periodic=None,
    ):
        self.max_components = max_components
        self.criterion = criterion
        self.covariance_type = covariance_type
        self.min_density = min_density
        self.reg_covar = reg_covar
        self.random_state = random_state
        self.periodic = periodic

    def fit(self, demonstrations):
        """Learn from ``[(Z (n, d), C (n,)), ...]``: one mixture per commanded mode."""
        X, y, _ = _pairs(demonstrations)
        self._check_params()
        self.periodic_ = _check_periodic(self.periodic, X.shape[1])
        self.n_features_in_ = X.shape[1]
        modes, counts = np.unique(y, return_counts=True)
        kept = counts >= MIN_MODE_SAMPLES
        if not kept.any():
            raise ValueError(f"GMMPolicy needs a mode commanded at {MIN_MODE_SAMPLES} poses or more, got counts "
                             f"{dict(zip(modes.tolist(), counts.tolist()))}")
        self.n_samples_ = len(X)  # the poses it was given, those of a mode left out too (the bundle checks it)
        fitted = np.isin(y, modes[kept])
        X, y = X[fitted], y[fitted]
        self.classes_, counts = modes[kept], counts[kept]
        self.class_prior_ = counts / counts.sum()
        self.heading_offset_ = np.empty((len(self.classes_), len(self.periodic_)))
        self.mixtures_: list[GaussianMixture] = []
        self.criteria_: list[np.ndarray] = []
        for k, mode in enumerate(self.classes_):
            Xm = X[y == mode]
            for j, (dim, bounds) in enumerate(self.periodic_.items()):
                self.heading_offset_[k, j] = _circular_mean(_phase(Xm[:, dim], bounds)) / _phase(1.0, bounds)
            best, scores = self._select(self._unwrap(Xm, k))
            self.mixtures_.append(best)
            self.criteria_.append(scores)
        self.n_components_ = np.array([gm.n_components for gm in self.mixtures_])
        return self

    def _check_params(self) -> None:
        if self.criterion not in ("aic", "bic"):
            raise ValueError(f"criterion must be 'aic' or 'bic', got {self.criterion!r}")
        if not _is_int(self.max_components) or self.max_components < 1:
            raise ValueError(f"max_components must be a positive integer, got {self.max_components!r}")
        if not (_is_real(self.min_density) and self.min_density >= 0):
            raise ValueError(f"min_density must be a non-negative number, got {self.min_density!r}")
        if self.covariance_type not in _COVARIANCE_SHAPES:
            raise ValueError(f"covariance_type must be one of {sorted(_COVARIANCE_SHAPES)}, got {self.covariance_type!r}")
        if not (_is_real(self.reg_covar) and self.reg_covar >= 0):
            raise ValueError(f"reg_covar must be a non-negative number, got {self.reg_covar!r}")
        if self.random_state is not None and not _is_int(self.random_state):
            raise ValueError(f"random_state must be None or an integer, got {self.random_state!r}")

    def _select(self, Xm: np.ndarray) -> tuple[GaussianMixture, np.ndarray]:
        """The mixture with the lowest information criterion among 1..max_components components (at most one
        per sample), and the criterion of every candidate."""
        from sklearn.mixture import GaussianMixture

        candidates = [
            GaussianMixture(
                n_components=n,
                covariance_type=self.covariance_type,
                reg_covar=self.reg_covar,
                random_state=self.random_state,
            ).fit(Xm)
            for n in range(1, min(int(self.max_components), len(Xm)) + 1)
        ]
        scores = np.array([gm.aic(Xm) if self.criterion == "aic" else gm.bic(Xm) for gm in candidates])
        return candidates[int(scores.argmin())], scores

    def _unwrap(self, X: np.ndarray, k: int) -> np.ndarray:
        out = X.copy()
        for j, (dim, (low, high)) in enumerate(self.periodic_.items()):
            period = high - low
            out[:, dim] = wrap((X[:, dim] - self.heading_offset_[k, j])[:, None], np.array([period]),
                               np.array([-period / 2]))[:, 0]
        return out

    def joint_log_density(self, X) -> np.ndarray:
        """``log π_m p(x | m)`` for every pose and mode, shape (n, K), columns in ``classes_``."""
        X = _check_X(X, self.n_features_in_)
        return np.column_stack(
            [np.log(p) + gm.score_samples(self._unwrap(X, k)) for k, (p, gm) in enumerate(zip(self.class_prior_, self.mixtures_))]
        )

    def predict_proba(self, X) -> np.ndarray:
        """Posterior ``p(m | x)`` (n, K), columns in ``classes_``."""
        joint = self.joint_log_density(X)
        return np.exp(joint - logsumexp(joint, axis=1, keepdims=True))

    def predict(self, X) -> np.ndarray:
        """Most probable mode; −1 where its joint density ``π_m̂ p(x | m̂)`` is below ``min_density``."""
        joint = self.joint_log_density(X)
        best = joint.argmax(axis=1)
        floor = np.log(self.min_density) if self.min_density > 0 else -np.inf
        return np.where(joint[np.arange(len(joint)), best] < floor, HELP, self.classes_[best])

    def to_dict(self) -> dict:
        """Plain msgpack-able dict (hyper-parameters, priors, heading offsets, every mixture's parameters)."""
        return {
            "kind": type(self).__name__,
            "version": SERIAL_VERSION,
            "params": {
                "max_components": int(self.max_components),
                "criterion": self.criterion,
                "covariance_type": self.covariance_type,
                "min_density": float(self.min_density),
                "reg_covar": float(self.reg_covar),
                "random_state": self.random_state,
                "periodic": _periodic_list(self.periodic_),
            },
            "classes": self.classes_.tolist(),
            "class_prior": self.class_prior_.tolist(),
            "heading_offset": self.heading_offset_.tolist(),
            "criteria": [c.tolist() for c in self.criteria_],
            "n_samples": int(self.n_samples_),
            "mixtures": [
                {name: getattr(gm, f"{name}_").tolist() for name in _MIXTURE_ARRAYS} for gm in self.mixtures_
            ],
        }

    @classmethod
    def from_dict(cls, data: dict) -> "GMMPolicy":
        """The fitted policy ``to_dict`` described; ValueError naming what is malformed."""
        with _malformed(cls):
            policy = cls(**_params(data, cls))
            policy._check_params()
            policy.classes_ = _mode_codes(data["classes"], "GMMPolicy classes")
            K = len(policy.classes_)
            policy.class_prior_ = _finite(data["class_prior"], "GMMPolicy class_prior")
            policy.heading_offset_ = _finite(data["heading_offset"], "GMMPolicy heading_offset")
            if data["version"] == 1 and policy.heading_offset_.ndim == 1:  # one heading per mode
                policy.heading_offset_ = policy.heading_offset_[:, None]
            policy.criteria_ = [_finite(c, "GMMPolicy criteria") for c in data["criteria"]]
            policy.n_samples_ = data["n_samples"]
            if K == 0 or len(set(policy.classes_.tolist())) != K:
                raise ValueError(f"GMMPolicy data: classes must be distinct mode codes, got {policy.classes_.tolist()}")
            if K == 0 or not data["mixtures"] or not isinstance(data["mixtures"][0], dict):
                raise ValueError("GMMPolicy data: need at least one mode and its mixture")
            means = _finite(data["mixtures"][0].get("means", []), "GMMPolicy mixture means")
            if means.ndim != 2 or means.shape[1] < 1:
                raise ValueError(f"GMMPolicy data: mixture means must be (S, d), got shape {means.shape}")
            policy.n_features_in_ = means.shape[1]
            policy.periodic_ = _check_periodic(policy.periodic, policy.n_features_in_)
            offsets = (K, len(policy.periodic_))
            if policy.class_prior_.shape != (K,) or policy.heading_offset_.shape != offsets or len(policy.criteria_) != K:
                raise ValueError("GMMPolicy data: class_prior, heading_offset and criteria need one entry per mode "
                                 f"(heading_offset {offsets}: one per periodic dimension)")
            if np.any(policy.class_prior_ <= 0) or abs(policy.class_prior_.sum() - 1) > 1e-6:
                raise ValueError("GMMPolicy data: class priors must be positive and sum to 1")
            if not _is_int(policy.n_samples_) or policy.n_samples_ < K:
                raise ValueError(f"GMMPolicy data: n_samples must be an integer ≥ {K}, got {policy.n_samples_!r}")
            if len(data["mixtures"]) != K:
                raise ValueError(f"GMMPolicy data: need one mixture per mode ({K}), got {len(data['mixtures'])}")
            policy.mixtures_ = [policy._mixture(raw) for raw in data["mixtures"]]
            policy.n_components_ = np.array([gm.n_components for gm in policy.mixtures_])
            if any(n > policy.max_components or len(c) < n for n, c in zip(policy.n_components_, policy.criteria_)):
                raise ValueError("GMMPolicy data: a mixture has more components than max_components or its criteria")
            return policy

    def _mixture(self, raw: dict) -> GaussianMixture:
        """A fitted ``GaussianMixture`` rebuilt from its parameter arrays, their shapes checked."""
        if not isinstance(raw, dict) or set(raw) != set(_MIXTURE_ARRAYS):
            raise ValueError(f"GMMPolicy data: a mixture must hold exactly {list(_MIXTURE_ARRAYS)}")
        arrays = {name: _finite(raw[name], f"GMMPolicy mixture {name}") for name in _MIXTURE_ARRAYS}
        n = len(arrays["weights"])
        weights = arrays["weights"]
        if n == 0 or weights.shape != (n,) or np.any(weights < 0) or abs(weights.sum() - 1) > 1e-6:
            raise ValueError("GMMPolicy data: mixture weights must be (S,) with S ≥ 1, non-negative, summing to 1")
        d = self.n_features_in_
        if arrays["means"].shape != (n, d):
            raise ValueError(f"GMMPolicy data: mixture means must be ({n}, {d}), got {arrays['means'].shape}")
        shape = _COVARIANCE_SHAPES[self.covariance_type](n, d)
        for name in ("covariances", "precisions_cholesky"):
            if arrays[name].shape != shape:
                raise ValueError(f"GMMPolicy data: {self.covariance_type} {name} must be {shape}, "
                                 f"got {arrays[name].shape}")
        from sklearn.mixture import GaussianMixture

        gm = GaussianMixture(n_components=n, covariance_type=self.covariance_type, reg_covar=self.reg_covar)
        for name, array in arrays.items():
            setattr(gm, f"{name}_", array)
        gm.n_features_in_ = d
        return gm


class BCPolicy:
    """Behaviour cloning with memory: gradient-boosted trees on (pose, previous mode) -> next mode.

    Features: the state embedded as KNN embeds it (the hexapod's x, y, cos θ, sin θ) and a one-hot of the
    previous command, standardised with the
    training set's means and standard deviations (a constant feature keeps unit scale). The decision at pose
    ``Z[t]`` is learnt as ``(Z[t], C[t-1]) -> C[t]``; before a demonstration's first command the robot stands
    in ``initial_mode``. A query's previous mode must be ``initial_mode`` or a mode the policy outputs
    (``previous_modes_``): the only modes a robot it drives can be in.

    The booster is scikit-learn's ``HistGradientBoostingClassifier`` with a fixed number of iterations (early
    stopping's stratified validation split cannot hold out a mode demonstrated once, and every demonstrated
    decision should count), fitted on one OpenMP thread (threadpoolctl, a dependency of scikit-learn). After
    ``fit`` only its trees are kept, as flat node arrays that prediction walks in numpy: what ``to_dict`` writes
    is all a loaded policy needs, and it predicts what the booster did.

    No −1: behaviour cloning as practitioners deploy it always acts, so ``predict`` gives the most probable
    mode at every pose, however far from the demonstrations.

    Parameters
    ----------
    max_iter, learning_rate, max_leaf_nodes, min_samples_leaf, l2_regularization
        The booster's (``HistGradientBoostingClassifier``'s defaults).
    initial_mode : int
        The mode the robot stands in before its first command (C[-1]); HS, standing high, by default.
    random_state : int or None
        Passed to the booster, which draws only to subsample more than 200 000 poses for its bins.
    periodic : {dim: (low, high)} or None
        The state's periodic dimensions (module docstring); None: none.
    """

    def __init__(
        self,
        max_iter: int = 100,
        learning_rate: float = 0.1,
        max_leaf_nodes: int = 31,
        min_samples_leaf: int = 20,
        l2_regularization: float = 0.0,
        initial_mode: int = HS,
        random_state: int | None = None,
        periodic=None,
    ):
        self.periodic = periodic
        self.max_iter = max_iter
        self.learning_rate = learning_rate
        self.max_leaf_nodes = max_leaf_nodes
        self.min_samples_leaf = min_samples_leaf
        self.l2_regularization = l2_regularization
        self.initial_mode = initial_mode
        self.random_state = random_state

    def fit(self, demonstrations):
        """Learn from ``[(Z (n, d), C (n,)), ...]``: the command C[t] at state Z[t] after C[t-1]."""
        self._check_params()
        X, y, previous = _pairs(demonstrations, self.initial_mode)
        self.periodic_ = _check_periodic(self.periodic, X.shape[1])
        self.n_features_in_ = X.shape[1]
        self.classes_ = np.unique(y)
        unknown = sorted(set(self.classes_.tolist()) - set(WALK_MODES))
        if unknown:
            raise ValueError(f"BCPolicy learns the walking modes {WALK_MODES}; the demonstrations command {unknown}")
        self.previous_modes_ = np.union1d(self.classes_, [self.initial_mode])
        raw = self._raw_features(X, previous)
        spread = raw.std(axis=0)
        self.feature_mean_ = raw.mean(axis=0)
        self.feature_scale_ = np.where(spread > 1e-12, spread, 1.0)
        self.n_samples_ = len(X)
        if len(self.classes_) == 1:  # nothing to tell apart: no tree, the one mode with probability 1
            self.n_iter_, self.baseline_ = 0, np.zeros(1)
            self._set_trees(*(np.zeros(0, dtype=dtype) for dtype in (int, int, float, int, int, float)))
            return self
        from sklearn.ensemble import HistGradientBoostingClassifier
        from threadpoolctl import threadpool_limits

        booster = HistGradientBoostingClassifier(
            max_iter=int(self.max_iter), learning_rate=float(self.learning_rate),
            max_leaf_nodes=int(self.max_leaf_nodes), min_samples_leaf=int(self.min_samples_leaf),
            l2_regularization=float(self.l2_regularization), early_stopping=False, random_state=self.random_state,
        )
        # one OpenMP thread: on a few thousand poses more gain nothing, and on a busy machine their barriers
        # wait for descheduled threads, which makes the fit hundreds of times slower
        with threadpool_limits(limits=1, user_api="openmp"):
            booster.fit(self.features(X, previous), y)
        self.n_iter_ = int(booster.n_iter_)
        self.baseline_ = booster._baseline_prediction.ravel().astype(float)
        self._set_trees(*_flat_trees([tree.nodes for iteration in booster._predictors for tree in iteration]))
        return self

    def _check_params(self) -> None:
        if not _is_int(self.max_iter) or self.max_iter < 1:
            raise ValueError(f"max_iter must be a positive integer, got {self.max_iter!r}")
        if not (_is_real(self.learning_rate) and self.learning_rate > 0):
            raise ValueError(f"learning_rate must be a positive number, got {self.learning_rate!r}")
        if not _is_int(self.max_leaf_nodes) or self.max_leaf_nodes < 2:
            raise ValueError(f"max_leaf_nodes must be an integer ≥ 2, got {self.max_leaf_nodes!r}")
        if not _is_int(self.min_samples_leaf) or self.min_samples_leaf < 1:
            raise ValueError(f"min_samples_leaf must be a positive integer, got {self.min_samples_leaf!r}")
        if not (_is_real(self.l2_regularization) and self.l2_regularization >= 0):
            raise ValueError(f"l2_regularization must be a non-negative number, got {self.l2_regularization!r}")
        if not _is_int(self.initial_mode) or self.initial_mode not in WALK_MODES:
            raise ValueError(f"initial_mode must be a walking mode code {WALK_MODES}, got {self.initial_mode!r}")
        if self.random_state is not None and not _is_int(self.random_state):
            raise ValueError(f"random_state must be None or an integer, got {self.random_state!r}")

    def _set_trees(self, roots, feature, threshold, left, right, value) -> None:
        self.tree_roots_ = roots
        self.node_feature_, self.node_threshold_ = feature, threshold
        self.node_left_, self.node_right_ = left, right  # -1 at a leaf
        self.node_value_ = value

    def _raw_features(self, X: np.ndarray, previous: np.ndarray) -> np.ndarray:
        one_hot = previous[:, None] == self.previous_modes_[None, :]
        return np.column_stack([_embed(X, self.periodic_), one_hot])

    def features(self, X, previous) -> np.ndarray:
        """The standardised features (n, d + number of periodic dimensions + len(previous_modes_)) of states X
        (n, d) after ``previous`` (one mode code for every pose, or (n,) of them)."""
        X = _check_X(X, self.n_features_in_)
        previous = np.asarray(previous)
        if previous.ndim == 0:
            previous = np.full(len(X), previous)
        if previous.shape != (len(X),) or previous.dtype.kind not in "iu":
            raise ValueError(f"previous must be one integer mode code or {len(X)} of them, got {previous.tolist()}")
        unknown = sorted(set(previous.tolist()) - set(self.previous_modes_.tolist()))
        if unknown:
            raise ValueError(f"previous modes {unknown} are none the policy can be in: initial mode "
                             f"{self.initial_mode} or an output {self.classes_.tolist()}")
        return (self._raw_features(X, previous) - self.feature_mean_) / self.feature_scale_

    def _raw_predict(self, F: np.ndarray) -> np.ndarray:
        """The booster's raw scores (n, k): every tree walked from its root to a leaf, all at once."""
        rows = np.arange(len(F))[:, None]
        node = np.tile(self.tree_roots_, (len(F), 1))
        inner = self.node_left_[node] >= 0
        while inner.any():
            go_left = F[rows, self.node_feature_[node]] <= self.node_threshold_[node]
            node = np.where(inner, np.where(go_left, self.node_left_[node], self.node_right_[node]), node)
            inner = self.node_left_[node] >= 0
        k = len(self.baseline_)  # trees come k per boosting iteration, one per column of the scores
        return self.baseline_ + self.node_value_[node].reshape(len(F), -1, k).sum(axis=1)

    def predict_proba(self, X, previous) -> np.ndarray:
        """``p(m | x, previous)`` (n, K), columns in ``classes_``; two modes share one logit, as in the booster."""
        raw = self._raw_predict(self.features(X, previous))
        if len(self.classes_) == 2:
            second = expit(raw[:, 0])
            return np.column_stack([1.0 - second, second])
        return softmax(raw, axis=1)

    def predict(self, X, previous) -> np.ndarray:
        """The most probable mode at each pose after ``previous`` (never −1: see the class docstring)."""
        return self.classes_[self.predict_proba(X, previous).argmax(axis=1)]

    def to_dict(self) -> dict:
        """Plain msgpack-able dict (hyper-parameters, feature standardisation, the trees); see ``from_dict``."""
        return {
            "kind": type(self).__name__,
            "version": SERIAL_VERSION,
            "params": {
                "periodic": _periodic_list(self.periodic_),
                "max_iter": int(self.max_iter),
                "learning_rate": float(self.learning_rate),
                "max_leaf_nodes": int(self.max_leaf_nodes),
                "min_samples_leaf": int(self.min_samples_leaf),
                "l2_regularization": float(self.l2_regularization),
                "initial_mode": int(self.initial_mode),
                "random_state": self.random_state,
            },
            "classes": self.classes_.tolist(),
            "n_features_in": int(self.n_features_in_),
            "feature_mean": self.feature_mean_.tolist(),
            "feature_scale": self.feature_scale_.tolist(),
            "n_samples": int(self.n_samples_),
            "n_iter": int(self.n_iter_),
            "baseline": self.baseline_.tolist(),
            "trees": {name: getattr(self, attribute).tolist() for name, attribute in _TREE_ARRAYS.items()},
        }

    @classmethod
    def from_dict(cls, data: dict) -> BCPolicy:
        """The fitted policy ``to_dict`` described; ValueError naming what is malformed."""
        with _malformed(cls):
            policy = cls(**_params(data, cls))
            policy._check_params()
            policy.classes_ = _mode_codes(data["classes"], "BCPolicy classes")
            K = len(policy.classes_)
            if K == 0 or not np.array_equal(policy.classes_, np.unique(policy.classes_)) or not set(
                    policy.classes_.tolist()) <= set(WALK_MODES):
                raise ValueError(f"BCPolicy data: classes must be distinct walking mode codes {WALK_MODES} in "
                                 f"increasing order, got {policy.classes_.tolist()}")
            policy.previous_modes_ = np.union1d(policy.classes_, [policy.initial_mode])
            policy.feature_mean_ = _finite(data["feature_mean"], "BCPolicy feature_mean")
            policy.feature_scale_ = _finite(data["feature_scale"], "BCPolicy feature_scale")
            n_state = 3 if data["version"] == 1 else data["n_features_in"]  # version 1: the hexapod's pose
            if not _is_int(n_state) or n_state < 1:
                raise ValueError(f"BCPolicy data: n_features_in must be a positive integer, got {n_state!r}")
            policy.n_features_in_, policy.periodic_ = n_state, _check_periodic(policy.periodic, n_state)
            # the state's features (one per dimension, one more per periodic one) and one per previous mode
            n_features = n_state + len(policy.periodic_) + len(policy.previous_modes_)
            if policy.feature_mean_.shape != (n_features,) or policy.feature_scale_.shape != (n_features,) or np.any(
                    policy.feature_scale_ <= 0):
                raise ValueError(f"BCPolicy data: feature_mean and feature_scale must be {n_features} numbers "
                                 "(the state's features and one per previous mode), the scales positive")
            policy.n_samples_, policy.n_iter_ = data["n_samples"], data["n_iter"]
            if not _is_int(policy.n_samples_) or policy.n_samples_ < 1:
                raise ValueError(f"BCPolicy data: n_samples must be a positive integer, got {policy.n_samples_!r}")
            if not _is_int(policy.n_iter_) or not 0 <= policy.n_iter_ <= policy.max_iter or (K == 1) != (
                    policy.n_iter_ == 0):
                raise ValueError(f"BCPolicy data: n_iter must be an integer in 1..max_iter (0 for a single mode), "
                                 f"got {policy.n_iter_!r}")
            policy.baseline_ = _finite(data["baseline"], "BCPolicy baseline")
            k = 1 if K == 2 else K
            if policy.baseline_.shape != (k,):
                raise ValueError(f"BCPolicy data: baseline must hold {k} scores for {K} modes, "
                                 f"got {policy.baseline_.shape}")
            policy._set_trees(*_checked_trees(data["trees"], policy.n_iter_ * k, n_features))
            return policy


#: 2: the state's dimension read from the data and ``periodic`` a parameter (1: the hexapod's (x, y, θ))
SERIAL_VERSION = 2
_MIXTURE_ARRAYS = ("weights", "means", "covariances", "precisions_cholesky")
#: shape of a mixture's covariances (and precision Cholesky factors) per covariance type, for S components
_COVARIANCE_SHAPES = {
    "full": lambda n, d: (n, d, d),
    "tied": lambda n, d: (d, d),
    "diag": lambda n, d: (n, d),
    "spherical": lambda n, d: (n,),
}


def _is_int(value) -> bool:
    return isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))


def _is_real(value) -> bool:
    return (isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_))
            and math.isfinite(value))


def _finite(values, what: str) -> np.ndarray:
    """``values`` (nested lists of numbers) as a float array; ValueError unless every entry is a finite number."""
    array = np.asarray(values)
    if array.dtype.kind not in "iuf" or not np.all(np.isfinite(array)):
        raise ValueError(f"{what} must hold finite numbers only")
    return array.astype(float)


def _integers(values, what: str, kind: str = "integers") -> np.ndarray:
    """``values`` as an int array; ValueError unless it is a flat list of integers."""
    if not isinstance(values, list) or not all(_is_int(v) for v in values):
        raise ValueError(f"{what} must be a list of {kind}")
    return np.asarray(values, dtype=np.int64)


def _mode_codes(values, what: str) -> np.ndarray:
    return _integers(values, what, "integer mode codes")


#: BCPolicy's node arrays: their name in ``to_dict`` -> the attribute
_TREE_ARRAYS = {"roots": "tree_roots_", "feature": "node_feature_", "threshold": "node_threshold_",
                "left": "node_left_", "right": "node_right_", "value": "node_value_"}


def _flat_trees(trees: list[np.ndarray]) -> tuple[np.ndarray, ...]:
    """scikit-learn's tree predictors' node records as one set of node arrays (roots, feature, threshold, left,
    right, value), the children indexing the whole set and -1 at a leaf."""
    sizes = np.array([len(nodes) for nodes in trees])
    roots = np.cumsum(sizes) - sizes
    nodes = np.concatenate(trees)
    leaf = nodes["is_leaf"].astype(bool)
    offset = np.repeat(roots, sizes)
    left = np.where(leaf, -1, nodes["left"].astype(np.int64) + offset)
    right = np.where(leaf, -1, nodes["right"].astype(np.int64) + offset)
    feature = np.where(leaf, 0, nodes["feature_idx"]).astype(np.int64)
    return roots, feature, np.where(leaf, 0.0, nodes["num_threshold"]), left, right, np.where(leaf, nodes["value"], 0.0)


def _checked_trees(raw, n_trees: int, n_features: int) -> tuple[np.ndarray, ...]:
    """BCPolicy's node arrays from ``to_dict``'s "trees", checked so that every walk from a root ends at a leaf
    of the same tree."""
    if not isinstance(raw, dict) or set(raw) != set(_TREE_ARRAYS):
        raise ValueError(f"BCPolicy data: trees must hold exactly {list(_TREE_ARRAYS)}")
    roots, feature, left, right = (_integers(raw[name], f"BCPolicy trees {name}")
                                   for name in ("roots", "feature", "left", "right"))
    threshold, value = (_finite(raw[name], f"BCPolicy trees {name}") for name in ("threshold", "value"))
    n = len(feature)
    if any(array.shape != (n,) for array in (threshold, left, right, value)):
        raise ValueError(f"BCPolicy data: every node array needs the {n} entries of trees feature")
    if roots.shape != (n_trees,) or (n > 0 if n_trees == 0 else (
            roots[0] != 0 or np.any(np.diff(roots) <= 0) or roots[-1] >= n)):
        raise ValueError(f"BCPolicy data: trees need {n_trees} roots (n_iter per mode score), increasing from "
                         f"node 0, got {roots.size}")
    node = np.arange(n)
    end = np.append(roots[1:], n)[np.searchsorted(roots, node, side="right") - 1]  # past the node's own tree
    leaf = (left == -1) & (right == -1)
    split = (node < left) & (left < end) & (node < right) & (right < end) & (0 <= feature) & (feature < n_features)
    if not np.all(leaf | split):
        raise ValueError(f"BCPolicy data: a split's children must come after it in its own tree (-1 for both at "
                         f"a leaf) and its feature must be one of the {n_features}")
    return roots, feature, threshold, left, right, value


def _params(data: dict, cls: type) -> dict:
    """The constructor's parameters of a serialised baseline; a version-1 one (no ``periodic``) is the hexapod's."""
    if not isinstance(data, dict) or data.get("kind") != cls.__name__:
        raise ValueError(f"not a {cls.__name__} dict (kind={data.get('kind') if isinstance(data, dict) else None!r})")
    version = data.get("version")
    if version not in (1, SERIAL_VERSION) or isinstance(version, bool):
        raise ValueError(f"unsupported {cls.__name__} version {version!r}, expected 1 or {SERIAL_VERSION}")
    params = dict(data["params"])
    if version == 1:
        if "periodic" in params:
            raise ValueError(f"a version-1 {cls.__name__} has no periodic parameter")
        params["periodic"] = dict(HEXAPOD_PERIODIC)
        return params
    raw = params.get("periodic")
    if not isinstance(raw, list) or not all(isinstance(item, list) and len(item) == 3 for item in raw):
        raise ValueError(f"{cls.__name__} periodic must be a list of [dim, low, high], got {raw!r}")
    params["periodic"] = {item[0]: (item[1], item[2]) for item in raw} or None
    return params


@contextmanager
def _malformed(cls: type):
    """Turn the KeyError/TypeError of a malformed dict into a ValueError naming the class."""
    try:
        yield
    except (KeyError, TypeError, IndexError, AttributeError, OverflowError) as error:
        raise ValueError(f"{cls.__name__} data is malformed: {type(error).__name__}: {error}") from None

"""The paper's supervised baselines (§5.2), pose (x, y, θ) -> next mode with a −1 "call for help" rule, and
behaviour cloning with memory, (pose, previous mode) -> next mode, the baseline a practitioner would try today.

    from shared.baselines import BCPolicy, GMMPolicy, KNNPolicy
    knn = KNNPolicy(n_neighbors=1).fit([(Z, C), ...])     # Z (n, 3) poses, C (n,) commanded modes
    knn.predict(X)                                        # (n,) mode codes, −1 where no demo pose is near
    gmm = GMMPolicy(max_components=10, random_state=0).fit([(Z, C), ...])
    gmm.predict_proba(X)                                  # (n, K) posteriors, columns in gmm.classes_
    bc = BCPolicy(random_state=0).fit([(Z, C), ...])
    bc.predict(X, previous)                               # (n,) mode codes, never −1; previous: C[t-1] of each

All learn from the same pairs as the Bayesian mode model: pose ``Z[t]`` -> commanded mode ``C[t]``, decided
after ``C[t-1]`` (see shared/models.py). KNN and GMM see only the current pose; BC also the previous command,
the one piece of history a behaviour-cloning policy usually gets. Unlike the particle filter none of them
tracks a belief.

Heading: θ is periodic on [−π, π). KNN and BC embed it as (cos θ, sin θ) (see KNNPolicy); GMM fits each
mode's headings unwrapped around that mode's circular mean (see GMMPolicy).

No pickle: ``policy.to_dict()`` / ``Policy.from_dict(d)`` give and take plain msgpack-able dicts, validated on
the way in, so the fitted baselines travel with the model (shared/bundle.py).
"""

from __future__ import annotations

import math
from contextlib import contextmanager
from typing import TYPE_CHECKING

import numpy as np
from scipy.special import expit, logsumexp, softmax

from shared.gait import HELP, HS, STATE_DIMS, WALK_MODES
from shared.periodic import wrap_angle

if TYPE_CHECKING:
    from sklearn.mixture import GaussianMixture

# scikit-learn is imported where a baseline is fitted or rebuilt from its data, not with this module: it is the
# largest part of the policy service's import time (bench/import_time.py), and nothing else here needs it.

YAW = 2


def _pairs(demonstrations, initial_mode: int = HS) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Stack ``[(Z (n, 3), C (n,)), ...]`` into poses (N, 3), their commanded modes (N,) and the mode commanded
    before each (N,; ``initial_mode`` for each demonstration's C[-1]). A NaN row of Z (a step without
    measurement) gives no sample, but its mode is still the previous mode of the next row."""
    if demonstrations is None or len(demonstrations) == 0:
        raise ValueError("need at least one demonstration (Z (n, 3), C (n,))")
    poses, modes, previous = [], [], []
    for i, demo in enumerate(demonstrations):
        if len(demo) != 2:
            raise ValueError(f"demonstration {i} must be a pair (poses, modes)")
        Z, C = np.asarray(demo[0], dtype=float), np.asarray(demo[1])
        if Z.ndim != 2 or Z.shape[1] != STATE_DIMS or C.shape != (len(Z),):
            raise ValueError(f"demonstration {i}: expected poses (n, 3) and modes (n,), got {Z.shape} and {C.shape}")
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


def _check_X(X) -> np.ndarray:
    X = np.asarray(X, dtype=float)
    if X.ndim == 1 and X.shape == (STATE_DIMS,):
        X = X[None, :]
    if X.ndim != 2 or X.shape[1] != STATE_DIMS:
        raise ValueError(f"X must have shape (n, 3) holding (x, y, θ), got {np.shape(X)}")
    if not np.all(np.isfinite(X)):
        raise ValueError("X contains NaN or inf")
    return X


def _circular_mean(theta: np.ndarray) -> float:
    return float(np.arctan2(np.sin(theta).mean(), np.cos(theta).mean()))


class KNNPolicy:
    """k-nearest-neighbour mode classifier with a weighted ℓ2 metric and a distance cut-off.

    Metric: ``d² = (Δx/s_x)² + (Δy/s_y)² + (chord(Δθ)/s_θ)²`` where ``chord(Δθ) = |e^{iθ₁} − e^{iθ₂}|
    = 2 sin(|Δθ|/2)`` — θ enters as the point (cos θ, sin θ), so −π and π are the same heading and small
    heading differences count as the wrapped difference Δθ itself.

    Parameters
    ----------
    n_neighbors : int
        Neighbours voting (majority; ties go to the smaller mode code).
    feature_scale : "std" | None | (s_x, s_y, s_θ)
        "std": the training set's standard deviations of x and y and the circular standard deviation of θ
        (``sqrt(-2 ln R̄)``), so every feature counts in "spreads of the demonstrations"; None: raw units
        (metres, radians); a triple: those divisors (s_x, s_y, s_θ) as given.
    max_distance : float or None
        Output −1 when the nearest demonstration pose is farther than this (in the scaled units). The paper
        used 1000 in its raw units; the default 1.0 means "more than one data spread away from every
        demonstrated pose" — out of the demonstrated region (with feature_scale=None: 1 m / 1 rad). None:
        never −1.
    """

    def __init__(self, n_neighbors: int = 1, feature_scale="std", max_distance: float | None = 1.0):
        self.n_neighbors = n_neighbors
        self.feature_scale = feature_scale
        self.max_distance = max_distance

    def _resolve_scale(self, X: np.ndarray) -> np.ndarray:
        if self.feature_scale is None:
            return np.ones(STATE_DIMS)
        if isinstance(self.feature_scale, str):
            if self.feature_scale != "std":
                raise ValueError(f"feature_scale must be 'std', None or 3 positive numbers, got {self.feature_scale!r}")
            resultant = np.hypot(np.cos(X[:, YAW]).mean(), np.sin(X[:, YAW]).mean())
            spread = np.array([X[:, 0].std(), X[:, 1].std(), np.sqrt(-2.0 * np.log(max(resultant, 1e-300)))])
            return np.where(spread > 1e-12, spread, 1.0)  # a constant feature keeps unit weight
        scale = np.asarray(self.feature_scale, dtype=float)
        if scale.shape != (STATE_DIMS,) or not np.all(np.isfinite(scale)) or np.any(scale <= 0):
            raise ValueError(f"feature_scale must be 'std', None or 3 positive numbers, got {self.feature_scale!r}")
        return scale

    def _embed(self, X: np.ndarray) -> np.ndarray:
        s = self.scale_
        return np.column_stack(
            [X[:, 0] / s[0], X[:, 1] / s[1], np.cos(X[:, YAW]) / s[2], np.sin(X[:, YAW]) / s[2]]
        )

    def fit(self, demonstrations):
        """Learn from ``[(Z (n, 3), C (n,)), ...]``: every pose Z[t] labelled with its command C[t]."""
        X, y, _ = _pairs(demonstrations)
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
        self.classes_, self.labels_ = np.unique(y, return_inverse=True)
        self.n_samples_ = len(X)
        from sklearn.neighbors import NearestNeighbors

        self.index_ = NearestNeighbors(n_neighbors=int(self.n_neighbors)).fit(self._embed(X))
        return self

    def kneighbors(self, X) -> tuple[np.ndarray, np.ndarray]:
        """(distances (n, k), indices (n, k)) of the nearest training poses in the weighted metric."""
        return self.index_.kneighbors(self._embed(_check_X(X)))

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
            "params": {"n_neighbors": int(self.n_neighbors), "feature_scale": scale, "max_distance": self.max_distance},
            "scale": self.scale_.tolist(),
            "poses": self.poses_.tolist(),
            "labels": self.classes_[self.labels_].tolist(),
        }

    @classmethod
    def from_dict(cls, data: dict) -> "KNNPolicy":
        """The fitted policy ``to_dict`` described; ValueError naming what is malformed."""
        with _malformed(cls):
            policy = cls(**_params(data, cls))
            X = _check_X(data["poses"])
            y = _mode_codes(data["labels"], "KNNPolicy labels")
            scale = _finite(data["scale"], "KNNPolicy scale")
            if y.shape != (len(X),) or len(X) == 0:
                raise ValueError(f"KNNPolicy data: labels must match the {len(X)} poses (at least one), got {y.shape}")
            if scale.shape != (STATE_DIMS,) or np.any(scale <= 0):
                raise ValueError(f"KNNPolicy data: scale must be 3 positive numbers, got {scale.tolist()}")
            policy._check_params(len(X))
            policy._resolve_scale(X)  # feature_scale itself must be valid
            return policy._learn(X, y, scale)


#: fewest poses a mode needs for a Gaussian mixture of its own (GMMPolicy)
MIN_MODE_SAMPLES = 2


class GMMPolicy:
    """Gaussian-mixture class-conditional densities, Bayes rule, and a density floor for −1.

    One ``GaussianMixture`` per mode on (x, y, θ − μ_m) — headings unwrapped around the mode's circular mean
    μ_m, so a mode whose poses straddle ±π is not split in two; queries are unwrapped around the same μ_m.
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
    ):
        self.max_components = max_components
        self.criterion = criterion
        self.covariance_type = covariance_type
        self.min_density = min_density
        self.reg_covar = reg_covar
        self.random_state = random_state

    def fit(self, demonstrations):
        """Learn from ``[(Z (n, 3), C (n,)), ...]``: one mixture per commanded mode."""
        X, y, _ = _pairs(demonstrations)
        self._check_params()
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
        self.heading_offset_ = np.empty(len(self.classes_))
        self.mixtures_: list[GaussianMixture] = []
        self.criteria_: list[np.ndarray] = []
        for k, mode in enumerate(self.classes_):
            Xm = X[y == mode]
            self.heading_offset_[k] = _circular_mean(Xm[:, YAW])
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
        out[:, YAW] = wrap_angle(X[:, YAW] - self.heading_offset_[k])
        return out

    def joint_log_density(self, X) -> np.ndarray:
        """``log π_m p(x | m)`` for every pose and mode, shape (n, K), columns in ``classes_``."""
        X = _check_X(X)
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
            policy.criteria_ = [_finite(c, "GMMPolicy criteria") for c in data["criteria"]]
            policy.n_samples_ = data["n_samples"]
            if K == 0 or len(set(policy.classes_.tolist())) != K:
                raise ValueError(f"GMMPolicy data: classes must be distinct mode codes, got {policy.classes_.tolist()}")
            if policy.class_prior_.shape != (K,) or policy.heading_offset_.shape != (K,) or len(policy.criteria_) != K:
                raise ValueError("GMMPolicy data: class_prior, heading_offset and criteria need one entry per mode")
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
        if arrays["means"].shape != (n, STATE_DIMS):
            raise ValueError(f"GMMPolicy data: mixture means must be ({n}, 3), got {arrays['means'].shape}")
        shape = _COVARIANCE_SHAPES[self.covariance_type](n)
        for name in ("covariances", "precisions_cholesky"):
            if arrays[name].shape != shape:
                raise ValueError(f"GMMPolicy data: {self.covariance_type} {name} must be {shape}, "
                                 f"got {arrays[name].shape}")
        from sklearn.mixture import GaussianMixture

        gm = GaussianMixture(n_components=n, covariance_type=self.covariance_type, reg_covar=self.reg_covar)
        for name, array in arrays.items():
            setattr(gm, f"{name}_", array)
        gm.n_features_in_ = STATE_DIMS
        return gm


class BCPolicy:
    """Behaviour cloning with memory: gradient-boosted trees on (pose, previous mode) -> next mode.

    Features: x, y, cos θ, sin θ (θ is periodic) and a one-hot of the previous command, standardised with the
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
    ):
        self.max_iter = max_iter
        self.learning_rate = learning_rate
        self.max_leaf_nodes = max_leaf_nodes
        self.min_samples_leaf = min_samples_leaf
        self.l2_regularization = l2_regularization
        self.initial_mode = initial_mode
        self.random_state = random_state

    def fit(self, demonstrations):
        """Learn from ``[(Z (n, 3), C (n,)), ...]``: the command C[t] at pose Z[t] after C[t-1]."""
        self._check_params()
        X, y, previous = _pairs(demonstrations, self.initial_mode)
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
        return np.column_stack([X[:, 0], X[:, 1], np.cos(X[:, YAW]), np.sin(X[:, YAW]), one_hot])

    def features(self, X, previous) -> np.ndarray:
        """The standardised features (n, 4 + len(previous_modes_)) of poses X (n, 3) after ``previous`` (one
        mode code for every pose, or (n,) of them)."""
        X = _check_X(X)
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
                "max_iter": int(self.max_iter),
                "learning_rate": float(self.learning_rate),
                "max_leaf_nodes": int(self.max_leaf_nodes),
                "min_samples_leaf": int(self.min_samples_leaf),
                "l2_regularization": float(self.l2_regularization),
                "initial_mode": int(self.initial_mode),
                "random_state": self.random_state,
            },
            "classes": self.classes_.tolist(),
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
            n_features = 4 + len(policy.previous_modes_)
            policy.feature_mean_ = _finite(data["feature_mean"], "BCPolicy feature_mean")
            policy.feature_scale_ = _finite(data["feature_scale"], "BCPolicy feature_scale")
            if policy.feature_mean_.shape != (n_features,) or policy.feature_scale_.shape != (n_features,) or np.any(
                    policy.feature_scale_ <= 0):
                raise ValueError(f"BCPolicy data: feature_mean and feature_scale must be {n_features} numbers "
                                 "(4 pose features and one per previous mode), the scales positive")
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


SERIAL_VERSION = 1
_MIXTURE_ARRAYS = ("weights", "means", "covariances", "precisions_cholesky")
#: shape of a mixture's covariances (and precision Cholesky factors) per covariance type, for S components
_COVARIANCE_SHAPES = {
    "full": lambda n: (n, STATE_DIMS, STATE_DIMS),
    "tied": lambda n: (STATE_DIMS, STATE_DIMS),
    "diag": lambda n: (n, STATE_DIMS),
    "spherical": lambda n: (n,),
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
    if not isinstance(data, dict) or data.get("kind") != cls.__name__:
        raise ValueError(f"not a {cls.__name__} dict (kind={data.get('kind') if isinstance(data, dict) else None!r})")
    if data.get("version") != SERIAL_VERSION:
        raise ValueError(f"unsupported {cls.__name__} version {data.get('version')!r}, expected {SERIAL_VERSION}")
    return dict(data["params"])


@contextmanager
def _malformed(cls: type):
    """Turn the KeyError/TypeError of a malformed dict into a ValueError naming the class."""
    try:
        yield
    except (KeyError, TypeError, IndexError, AttributeError, OverflowError) as error:
        raise ValueError(f"{cls.__name__} data is malformed: {type(error).__name__}: {error}") from None

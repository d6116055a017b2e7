"""The paper's supervised baselines (§5.2): pose (x, y, θ) -> next mode, with a −1 "call for help" rule.

    from shared.baselines import KNNPolicy, GMMPolicy
    knn = KNNPolicy(n_neighbors=1).fit([(Z, C), ...])     # Z (n, 3) poses, C (n,) commanded modes
    knn.predict(X)                                        # (n,) mode codes, −1 where no demo pose is near
    gmm = GMMPolicy(max_components=10, random_state=0).fit([(Z, C), ...])
    gmm.predict_proba(X)                                  # (n, K) posteriors, columns in gmm.classes_

Both learn from the same pairs as the Bayesian mode model: pose ``Z[t]`` -> commanded mode ``C[t]``
(see shared/models.py). Unlike the particle filter they see only the current pose, no history.

Heading: θ is periodic on [−π, π). KNN embeds it as (cos θ, sin θ) (see KNNPolicy); GMM fits each mode's
headings unwrapped around that mode's circular mean (see GMMPolicy).

No pickle: ``policy.to_dict()`` / ``Policy.from_dict(d)`` give and take plain msgpack-able dicts, validated on
the way in, so the fitted baselines travel with the model (shared/bundle.py).
"""

from __future__ import annotations

import math
from contextlib import contextmanager

import numpy as np
from scipy.special import logsumexp
from sklearn.mixture import GaussianMixture
from sklearn.neighbors import NearestNeighbors

from shared.gait import HELP

STATE_DIMS = 3  # (x, y, θ)
YAW = 2


def _wrap(angle: np.ndarray) -> np.ndarray:
    return (np.asarray(angle, dtype=float) + np.pi) % (2.0 * np.pi) - np.pi


def _pairs(demonstrations) -> tuple[np.ndarray, np.ndarray]:
    """Stack ``[(Z (n, 3), C (n,)), ...]`` into poses (N, 3) and their commanded modes (N,)."""
    if demonstrations is None or len(demonstrations) == 0:
        raise ValueError("need at least one demonstration (Z (n, 3), C (n,))")
    poses, modes = [], []
    for i, demo in enumerate(demonstrations):
        if len(demo) != 2:
            raise ValueError(f"demonstration {i} must be a pair (poses, modes)")
        Z, C = np.asarray(demo[0], dtype=float), np.asarray(demo[1])
        if Z.ndim != 2 or Z.shape[1] != STATE_DIMS or C.shape != (len(Z),):
            raise ValueError(f"demonstration {i}: expected poses (n, 3) and modes (n,), got {Z.shape} and {C.shape}")
        if not np.all(np.isfinite(Z)):
            raise ValueError(f"demonstration {i}: poses contain NaN or inf")
        if C.size and not np.all(C == np.round(C)):
            raise ValueError(f"demonstration {i}: modes must be integer codes")
        poses.append(Z)
        modes.append(C.astype(int))
    X, y = np.concatenate(poses), np.concatenate(modes)
    if len(X) == 0:
        raise ValueError("demonstrations hold no pose")
    if np.any(y == HELP):
        raise ValueError(f"mode {HELP} is the 'call for help' output and cannot be a training label")
    return X, y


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
        X, y = _pairs(demonstrations)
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


class GMMPolicy:
    """Gaussian-mixture class-conditional densities, Bayes rule, and a density floor for −1.

    One ``GaussianMixture`` per mode on (x, y, θ − μ_m) — headings unwrapped around the mode's circular mean
    μ_m, so a mode whose poses straddle ±π is not split in two; queries are unwrapped around the same μ_m.
    Each mode's component count is the one of 1..max_components (at most its sample count) with the lowest
    AIC (or BIC) — ``criteria_[k][n - 1]`` keeps each candidate's score; class priors are the modes' sample
    shares. ``min_density`` is only read by ``predict``, so it can be changed without refitting.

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
        X, y = _pairs(demonstrations)
        self._check_params()
        self.classes_, counts = np.unique(y, return_counts=True)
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
        self.n_samples_ = len(X)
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
        out[:, YAW] = _wrap(X[:, YAW] - self.heading_offset_[k])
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
        gm = GaussianMixture(n_components=n, covariance_type=self.covariance_type, reg_covar=self.reg_covar)
        for name, array in arrays.items():
            setattr(gm, f"{name}_", array)
        gm.n_features_in_ = STATE_DIMS
        return gm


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


def _mode_codes(values, what: str) -> np.ndarray:
    """``values`` as an int array; ValueError unless it is a flat list of integers."""
    if not isinstance(values, list) or not all(_is_int(v) for v in values):
        raise ValueError(f"{what} must be a list of integer mode codes")
    return np.asarray(values, dtype=int)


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
    except (KeyError, TypeError, IndexError, AttributeError) as error:
        raise ValueError(f"{cls.__name__} data is malformed: {type(error).__name__}: {error}") from None

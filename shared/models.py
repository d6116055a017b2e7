"""Hybrid data-driven models of paper §3.2.2: state evolution p(x'|x,m) and mode evolution p(m'|x,m).

    from shared.models import HybridModel
    model = HybridModel(bandwidth=0.02, nu=0.01).fit([(Z, C), ...])
    model.state.density(x_next, x, m)      # (n,)  ratio of product-kernel mixtures
    model.state.sample(x, m, rng)          # (n, d) exact draws from that ratio
    model.mode.proba(x, m)                 # (n, K) rows on the simplex, columns in model.modes_
    model.get_params()                     # the constructor's parameters; encode_params(...) gives their wire form
    HybridModel.from_parts(state=StateModel(...), mode=ModeModel(...), **params)   # fitted parts, no fit

Indexing convention (used everywhere: filter, logger, demos reader)
-------------------------------------------------------------------
A demonstration is a pair ``(Z, C)``: ``Z[t]`` is the observed pose at step t and ``C[t]`` the mode
*commanded* at that pose. ``C[t]`` drives the move ``Z[t] -> Z[t+1]`` and was decided from
``(Z[t], C[t-1])``. Hence

* ``p(x' | x, m)`` is learned from the moves driven by m:   ``{(Z[t+1], Z[t]) : C[t] = m}``;
* ``p(m' | x, l)`` is learned from the decisions taken at x: ``{Z[t] : C[t-1] = l, C[t] = m'}``, t >= 1,
  and, when ``HybridModel(initial_mode=m0)`` says which mode the robot is in before its first command (C[-1],
  e.g. the hexapod's HS at rest), also from the first decision ``(m0 -> C[0])`` at ``Z[0]``.

A filter particle ``(x, m)`` therefore reads "at x, having arrived under mode m": its next mode is
``m' ~ p(m'|x, m)`` and its next state ``x' ~ p(x'|x, m')``. Grouping moves by the previous mode instead
would file every switching step under the wrong mode.
"""

from __future__ import annotations

import inspect
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import msgpack
import numpy as np
from scipy.special import logsumexp

from shared.density import SOLVERS, LPDensity, cv_kernel_bandwidth, log_gaussian_kernel_matrix, scott_bandwidth
from shared.gait import HELP
from shared.periodic import min_image, period_table, wrap_dims

SCHEMA = "mimic.hybrid-model"
SCHEMA_VERSION = 2
#: versions ``HybridModel.from_bytes`` reads (1: "hyper" without periodic and initial_mode)
READABLE_VERSIONS = (1, 2)
DEFAULT_MAX_BLOB_BYTES = 64 * 1024 * 1024
#: with bandwidth="cv", a density with fewer samples than this takes the width chosen on the pooled set
MIN_CV_SAMPLES = 10
#: estimators of the mode model's densities (HybridModel ``mode_density``)
MODE_DENSITIES = ("lp", "kernel")
#: how the state model turns its mixture into a prediction (HybridModel ``state_moves``, ``StateModel``)
STATE_MOVES = ("absolute", "displacement")

Periodic = Mapping[int, tuple[float, float]]
Progress = Callable[[int, int], None]
#: ``(pairs, X) -> (n, len(pairs))`` log mode densities ``log p(x | l, k)``, pairs as columns (l, k) of modes_
PairLogDensities = Callable[[Sequence[tuple[int, int]], np.ndarray], np.ndarray]
#: ``(m, X, uniforms) -> (n,)`` the state-model components of mode m drawn for the rows of X
ComponentPicks = Callable[[int, np.ndarray, np.ndarray], np.ndarray]


@dataclass(frozen=True)
class KernelMixture:
    """A fitted sparse mixture ``sum_i w_i prod_d N(y_d; c_id, h_d)`` — the unit the models store and ship."""

    centers: np.ndarray  # (S, d)
    weights: np.ndarray  # (S,)
    bandwidth: np.ndarray  # (d,)
    periodic: Periodic

    @classmethod
    def from_density(cls, density: LPDensity) -> "KernelMixture":
        return cls(
            np.asarray(density.centers_, dtype=float),
            np.asarray(density.weights_, dtype=float),
            np.asarray(density.bandwidth_, dtype=float),
            dict(density.periodic or {}),
        )

    @property
    def n_components(self) -> int:
        return len(self.weights)

    def restrict(self, dims: Sequence[int]) -> "KernelMixture":
        """The marginal over ``dims`` (exact for product kernels: same weights, fewer coordinates)."""
        dims = list(dims)
        periodic = {dims.index(d): r for d, r in self.periodic.items() if d in dims}
        return KernelMixture(self.centers[:, dims], self.weights, self.bandwidth[dims], periodic)

    def log_terms(self, X: np.ndarray) -> np.ndarray:
        """``log(w_i K(x, c_i))`` for every query row and component, shape (n, S)."""
        with np.errstate(divide="ignore"):
            log_w = np.log(self.weights)
        return log_gaussian_kernel_matrix(X, self.centers, self.bandwidth, self.periodic) + log_w

    def logpdf(self, X: np.ndarray) -> np.ndarray:
        return logsumexp(self.log_terms(X), axis=1)


def _tile_periodic(periodic: Periodic, n_dims: int) -> dict[int, tuple[float, float]]:
    """Periodic dims of the joint (x', x): each state dim appears twice."""
    joint = {}
    for dim, bounds in periodic.items():
        joint[dim] = bounds
        joint[dim + n_dims] = bounds
    return joint


def _fit_mixture(Y: np.ndarray, bandwidth, nu: float, solver: str, periodic: Periodic, estimator: str = "lp"):
    """Fit one density; returns (mixture, metadata). ``estimator`` "lp" solves Eq. 9 (a single sample is its own
    one-kernel mixture); "kernel" keeps every sample's kernel at weight 1/N ("cv": the width whose equal-weight
    mixture predicts held-out samples best)."""
    start = time.perf_counter()
    if estimator == "kernel" or len(Y) == 1:  # one sample's own kernel is also the LP's optimum
        if isinstance(bandwidth, str):
            bandwidth = cv_kernel_bandwidth(Y, dict(periodic) or None)
        h = np.broadcast_to(np.asarray(bandwidth, dtype=float), (Y.shape[1],)).copy()
        mixture = KernelMixture(wrap_dims(Y, periodic), np.full(len(Y), 1.0 / len(Y)), h, dict(periodic))
        sigma, objective = (None, None) if estimator == "kernel" else (0.0, 0.0)
    else:
        density = LPDensity(bandwidth=bandwidth, nu=nu, solver=solver, periodic=dict(periodic) or None).fit(Y)
        mixture = KernelMixture.from_density(density)
        sigma, objective = float(density.sigma_), float(density.objective_)
    meta = {
        "n_samples": int(len(Y)),
        "components": mixture.n_components,
        "sigma": sigma,
        "objective": objective,
        "bandwidth": mixture.bandwidth.tolist(),
        "fit_seconds": time.perf_counter() - start,
    }
    return mixture, meta


def _as_labels(m, n: int) -> np.ndarray:
    labels = np.asarray(m)
    if labels.ndim == 0:
        return np.full(n, int(labels))
    if labels.shape != (n,):
        raise ValueError(f"mode labels must be a scalar or shape ({n},), got shape {labels.shape}")
    return labels.astype(int)


def _as_states(x, n_dims: int, name: str) -> np.ndarray:
    X = np.asarray(x, dtype=float)
    if X.ndim == 1:
        X = X[None, :] if n_dims > 1 or X.size == 1 else X[:, None]
    if X.ndim != 2 or X.shape[1] != n_dims:
        raise ValueError(f"{name} must have shape (n, {n_dims}), got {np.shape(x)}")
    if not np.all(np.isfinite(X)):
        raise ValueError(f"{name} contains NaN or inf")
    return X


class StateModel:
    """Mode-dependent state evolution ``p(x'|x, m) = sum_i w_i K2(x', z'_i) K1(x, z_i) / sum_i w_i K1(x, z_i)``.

    One LP density per mode on the joint ``(x', x)`` with the product kernel K2·K1; the ratio is evaluated in
    the log domain so it stays bounded and well defined everywhere (K1 > 0), even far from the data.

    ``moves="displacement"`` keeps the fitted weights and widths but centres K2 on the particle's own pose moved
    by the component's move, ``K2(x' − x; z'_i − z_i)``: the same mixture of demonstrated moves, applied where
    the robot is instead of where the component's demonstration was. With "absolute" (the paper) a pose a
    kernel width away from a component predicts that component's end pose, off by up to that width; with
    "displacement" the prediction is off only by how the moves differ.
    """

    def __init__(self, mixtures: Mapping[int, KernelMixture], n_dims: int, periodic: Periodic,
                 moves: str = "absolute"):
        if moves not in STATE_MOVES:
            raise ValueError(f"moves must be one of {STATE_MOVES}, got {moves!r}")
        self.mixtures_ = dict(mixtures)
        self.n_dims_ = n_dims
        self.periodic_ = dict(periodic)
        self.moves_ = moves
        self.modes_ = np.array(sorted(self.mixtures_), dtype=int)
        # The x' (or move) and x halves of each joint, built once: density and sample run every filter step.
        self._halves_by_mode = {m: self._split(mix) for m, mix in self.mixtures_.items()}

    def _split(self, mix: KernelMixture) -> tuple[KernelMixture, KernelMixture]:
        d = self.n_dims_
        next_half, prev_half = mix.restrict(range(d)), mix.restrict(range(d, 2 * d))
        if self.moves_ == "displacement":
            move = min_image(next_half.centers - prev_half.centers, period_table(self.periodic_, d)[0])
            next_half = KernelMixture(move, next_half.weights, next_half.bandwidth, next_half.periodic)
        return next_half, prev_half

    def _mixture(self, m: int) -> KernelMixture:
        try:
            return self.mixtures_[int(m)]
        except KeyError:
            raise ValueError(f"mode {m} has no state model (modes with data: {self.modes_.tolist()})") from None

    def components(self, m: int) -> dict[str, np.ndarray]:
        """Raw arrays of mode m's mixture, split into the x' half ("next") and the x half ("prev"), and the
        centres of K2 (``"k2"``): the x' half, or the moves with ``moves="displacement"``."""
        mix, d = self._mixture(m), self.n_dims_
        return {
            "next": mix.centers[:, :d],
            "prev": mix.centers[:, d:],
            "k2": self._halves(m)[0].centers,
            "weights": mix.weights,
            "h_next": mix.bandwidth[:d],
            "h_prev": mix.bandwidth[d:],
        }

    def relative(self, x_next: np.ndarray, x: np.ndarray) -> np.ndarray:
        """Where K2 is evaluated for a move from ``x`` to ``x_next`` (..., d): ``x_next`` itself, or the move
        ``x_next − x`` (periodic dims at their nearest image) with ``moves="displacement"``."""
        if self.moves_ == "absolute":
            return x_next
        return min_image(x_next - x, period_table(self.periodic_, self.n_dims_)[0])

    def _halves(self, m: int) -> tuple[KernelMixture, KernelMixture]:
        self._mixture(m)  # a clear error for a mode without a state model
        return self._halves_by_mode[int(m)]

    def log_density(self, x_next, x, m) -> np.ndarray:
        X_next = _as_states(x_next, self.n_dims_, "x_next")
        X = _as_states(x, self.n_dims_, "x")
        if len(X_next) != len(X):
            raise ValueError(f"x_next and x must have the same length, got {len(X_next)} and {len(X)}")
        labels = _as_labels(m, len(X))
        out = np.empty(len(X))
        for mode in np.unique(labels):
            rows = labels == mode
            next_half, prev_half = self._halves(mode)
            log_prior = prev_half.log_terms(X[rows])  # log w_i K1(x, z_i)
            log_k2 = (next_half.log_terms(self.relative(X_next[rows], X[rows]))
                      - np.log(np.maximum(next_half.weights, 1e-300)))
            out[rows] = logsumexp(log_prior + log_k2, axis=1) - logsumexp(log_prior, axis=1)
        return out

    def density(self, x_next, x, m) -> np.ndarray:
        """``p(x'|x, m)`` for each row; x_next and x are (n, d), m a label or (n,) labels."""
        return np.exp(self.log_density(x_next, x, m))

    def component_picks(self, m: int, X: np.ndarray, uniforms: np.ndarray) -> np.ndarray:
        """(n,) the component of mode m's mixture drawn for each row of X with probability ∝ w_i K1(x, z_i): the
        first whose cumulative responsibility (in component order) reaches ``uniforms`` (n,) of the total."""
        next_half, prev_half = self._halves(m)
        log_resp = prev_half.log_terms(X)
        resp = np.exp(log_resp - log_resp.max(axis=1, keepdims=True))
        cumulative = np.cumsum(resp, axis=1)
        picks = (cumulative < uniforms[:, None] * cumulative[:, -1:]).sum(axis=1)
        return np.minimum(picks, next_half.n_components - 1)

    def sample(self, x, m, rng: np.random.Generator, component_picks: ComponentPicks | None = None) -> np.ndarray:
        """Draw x' exactly from the mixture: component ∝ w_i K1(x, z_i), then x' ~ K2(·, z'_i).
        ``component_picks(m, X, uniforms)`` draws the components, as ``StateModel.component_picks`` (the
        default) does; the filter passes its truncated kernels."""
        X = _as_states(x, self.n_dims_, "x")
        labels = _as_labels(m, len(X))
        out = np.empty_like(X)
        uniforms = rng.random(len(X))
        noise = rng.standard_normal(X.shape)
        picks_of = component_picks or self.component_picks
        for mode in np.unique(labels):
            rows = np.flatnonzero(labels == mode)
            next_half, _ = self._halves(mode)
            picks = picks_of(int(mode), X[rows], uniforms[rows])
            start = X[rows] if self.moves_ == "displacement" else 0.0
            out[rows] = start + next_half.centers[picks] + next_half.bandwidth * noise[rows]
        return wrap_dims(out, self.periodic_)


class ModeModel:
    """State-dependent mode evolution ``p(m'|x, l) ∝ T[l, m'] · p(x | l, m')`` (Bayes, paper §3.2.2).

    ``T`` counts the operator's transitions; ``p(x | l, m')`` is a kernel mixture on the poses where the operator
    went from l to m' (Eq. 9's sparse fit, or every pose's kernel: ``HybridModel(mode_density=...)``). Pairs
    never observed get probability 0. A previous mode never seen in the data falls back to the pooled rule
    ``p(m'|x) ∝ sum_l count[l, m'] p(x | l, m')`` (judge by the state alone).

    ``pooling`` λ ∈ [0, 1] mixes that pooled rule into every row: ``(1 − λ) p(m'|x, l) + λ p(m'|x)``. λ = 0 is
    the paper's model. The previous mode splits the decisions into up to K² small training sets; with few
    demonstrations each set covers little of the state space and the rule extrapolates poorly, while the
    pooled rule sees every decision (a backoff, as in n-gram smoothing). With λ > 0 unobserved pairs get the
    pooled probability instead of 0.
    """

    def __init__(
        self,
        modes: np.ndarray,
        counts: np.ndarray,
        mixtures: Mapping[tuple[int, int], KernelMixture],
        n_dims: int,
        pooling: float = 0.0,
    ):
        if not 0.0 <= float(pooling) <= 1.0:
            raise ValueError(f"mode pooling must lie in [0, 1], got {pooling}")
        self.n_dims_ = n_dims
        self.modes_ = np.asarray(modes, dtype=int)
        self.counts_ = np.asarray(counts, dtype=float)
        self.pooling_ = float(pooling)
        row_sums = self.counts_.sum(axis=1, keepdims=True)
        self.transition_ = np.divide(self.counts_, row_sums, out=np.zeros_like(self.counts_), where=row_sums > 0)
        self.mixtures_ = dict(mixtures)
        self._index = {int(m): k for k, m in enumerate(self.modes_)}

    def index_of(self, m: int) -> int:
        try:
            return self._index[int(m)]
        except KeyError:
            raise ValueError(f"unknown mode label {m}; known modes: {self.modes_.tolist()}") from None

    def pair_log_densities(self, pairs: Sequence[tuple[int, int]], X: np.ndarray) -> np.ndarray:
        """(n, len(pairs)) ``log p(x | l, k)`` of the mode densities of ``pairs`` (columns (l, k) of ``modes_``)."""
        return np.column_stack([self.mixtures_[(int(self.modes_[l]), int(self.modes_[k]))].logpdf(X)
                                for l, k in pairs])

    def _normalised(self, weighted_pairs, log_densities: np.ndarray) -> np.ndarray:
        """log of ``sum_pairs w · p(x | pair)`` per next mode, normalised over next modes; ``log_densities``
        (n, len(weighted_pairs)) holds each pair's ``log p(x | pair)``."""
        joint = np.full((len(log_densities), len(self.modes_)), -np.inf)
        for j, ((_, k), weight) in enumerate(weighted_pairs):
            joint[:, k] = np.logaddexp(joint[:, k], np.log(weight) + log_densities[:, j])
        return joint - logsumexp(joint, axis=1, keepdims=True)

    def _pooled_pairs(self):
        total = self.counts_.sum()
        return [((l, k), self.counts_[l, k] / total) for l, k in zip(*np.nonzero(self.counts_))]

    def log_proba(self, x, m, pair_log_densities: PairLogDensities | None = None) -> np.ndarray:
        """log of ``proba``. ``pair_log_densities(pairs, X)`` evaluates the mode densities, as
        ``ModeModel.pair_log_densities`` (the default) does exactly; the filter passes its truncated kernels."""
        X = _as_states(x, self.n_dims_, "x")
        labels = _as_labels(m, len(X))
        previous = {int(mode): self.index_of(mode) for mode in np.unique(labels)}  # unknown labels raise here
        densities = pair_log_densities or self.pair_log_densities
        K = len(self.modes_)
        if self.pooling_ > 0:  # every pair is needed on every row: evaluate each once
            pooled_pairs = self._pooled_pairs()
            table = densities([pair for pair, _ in pooled_pairs], X)
            column = {pair: j for j, (pair, _) in enumerate(pooled_pairs)}
            pooled = self._normalised(pooled_pairs, table)
            if self.pooling_ == 1.0:  # the previous mode has no weight left
                return pooled
        out = np.full((len(X), K), -np.inf)
        for mode, row in previous.items():
            rows = labels == mode
            if self.counts_[row].sum() > 0:
                pairs = [((row, k), self.transition_[row, k]) for k in range(K) if self.counts_[row, k] > 0]
            else:  # a previous mode never seen: judge by the state alone
                pairs = self._pooled_pairs()
            if self.pooling_ > 0:
                log_densities = table[np.ix_(rows, [column[pair] for pair, _ in pairs])]
            else:
                log_densities = densities([pair for pair, _ in pairs], X[rows])
            out[rows] = self._normalised(pairs, log_densities)
        if self.pooling_ > 0:
            with np.errstate(divide="ignore"):
                out = np.logaddexp(np.log1p(-self.pooling_) + out, np.log(self.pooling_) + pooled)
        return out

    def proba(self, x, m, pair_log_densities: PairLogDensities | None = None) -> np.ndarray:
        """``p(m'|x, m)`` for each row of x: shape (n, K), columns in ``modes_`` order, rows summing to 1
        (``pair_log_densities`` as for ``log_proba``)."""
        return np.exp(self.log_proba(x, m, pair_log_densities))


# ---------------------------------------------------------------------------------------------- parameters


def _is_number(value) -> bool:
    return not isinstance(value, (bool, np.bool_)) and isinstance(value, (int, float, np.integer, np.floating))


def _check_number(name: str, value, low: float, high: float, low_open: bool) -> float:
    interval = f"{'(' if low_open else '['}{low:g}, {high:g}]"
    if not _is_number(value) or not (low < float(value) <= high if low_open else low <= float(value) <= high):
        raise ValueError(f"{name} must be a number in {interval}, got {value!r}")
    return float(value)


def _check_bandwidth(value):
    expected = "a positive number, a list of positive numbers (one per state dimension) or 'cv'"
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if isinstance(value, str):
        if value != "cv":
            raise ValueError(f"bandwidth must be {expected}, got {value!r}")
        return value
    if _is_number(value):
        widths = [float(value)]
    elif isinstance(value, Sequence) and len(value) > 0 and all(_is_number(v) for v in value):
        widths = [float(v) for v in value]
    else:
        raise ValueError(f"bandwidth must be {expected}, got {value!r}")
    if not all(np.isfinite(h) and h > 0 for h in widths):
        raise ValueError(f"bandwidth must be {expected}, got {value!r}")
    return widths[0] if _is_number(value) else widths


def _check_periodic(value) -> dict[int, tuple[float, float]] | None:
    if value is None:
        return None
    if not isinstance(value, Mapping):
        raise ValueError(f"periodic must be None or a mapping {{dim: (low, high)}}, got {value!r}")
    periodic = {}
    for dim, bounds in value.items():
        _check_dim(dim)
        if not isinstance(bounds, (Sequence, np.ndarray)) or len(bounds) != 2 or not all(_is_number(b) for b in bounds):
            raise ValueError(f"periodic dimension {dim} needs bounds (low, high), got {bounds!r}")
        low, high = float(bounds[0]), float(bounds[1])
        if not (np.isfinite(low) and np.isfinite(high) and low < high):
            raise ValueError(f"periodic dimension {dim} needs finite bounds low < high, got ({low}, {high})")
        periodic[int(dim)] = (low, high)
    return dict(sorted(periodic.items())) or None


def _check_dim(dim) -> None:
    if isinstance(dim, (bool, np.bool_)) or not isinstance(dim, (int, np.integer)) or dim < 0:
        raise ValueError(f"periodic dimension {dim!r} must be a non-negative integer")


def check_params(params: Mapping) -> dict:
    """``HybridModel`` parameters (constructor form, every one of ``PARAM_NAMES``) checked one by one and
    returned normalised: plain floats and ints, ``periodic`` as ``{dim: (low, high)}`` or None. A ValueError
    names the parameter, its value and what it must be; checks that need the data are ``fit``'s."""
    if not isinstance(params, Mapping):
        raise ValueError(f"model parameters must be a mapping, got {type(params).__name__}")
    unknown, missing = sorted(set(params) - set(PARAM_NAMES)), [n for n in PARAM_NAMES if n not in params]
    if unknown or missing:
        raise ValueError(f"model parameters: unknown {unknown}, missing {missing}; expected {list(PARAM_NAMES)}")
    bandwidth = _check_bandwidth(params["bandwidth"])
    periodic = _check_periodic(params["periodic"])
    for dim, (low, high) in (periodic or {}).items():
        if isinstance(bandwidth, list) and dim >= len(bandwidth):
            raise ValueError(f"periodic dimension {dim} has no bandwidth (bandwidth has {len(bandwidth)} values)")
        width = None if isinstance(bandwidth, str) else bandwidth[dim] if isinstance(bandwidth, list) else bandwidth
        if width is not None and width > high - low:
            raise ValueError(f"bandwidth {width} of periodic dimension {dim} exceeds its period {high - low}")
    if params["solver"] not in SOLVERS:
        raise ValueError(f"solver must be one of {SOLVERS}, got {params['solver']!r}")
    if params["mode_density"] not in MODE_DENSITIES:
        raise ValueError(f"mode_density must be one of {MODE_DENSITIES}, got {params['mode_density']!r}")
    if params["state_moves"] not in STATE_MOVES:
        raise ValueError(f"state_moves must be one of {STATE_MOVES}, got {params['state_moves']!r}")
    initial_mode = params["initial_mode"]
    if initial_mode is not None and (
        isinstance(initial_mode, (bool, np.bool_)) or not isinstance(initial_mode, (int, np.integer))
        or initial_mode == HELP
    ):
        raise ValueError(f"initial_mode must be None or a mode code (an integer other than {HELP}), "
                         f"got {initial_mode!r}")
    return {
        "bandwidth": bandwidth,
        "nu": _check_number("nu", params["nu"], 0.0, 1.0, low_open=True),
        "solver": params["solver"],
        "periodic": periodic,
        "mode_pooling": _check_number("mode_pooling", params["mode_pooling"], 0.0, 1.0, low_open=False),
        "mode_density": params["mode_density"],
        "initial_mode": None if initial_mode is None else int(initial_mode),
        "state_moves": params["state_moves"],
    }


def encode_params(params: Mapping) -> dict:
    """The parameters in their JSON/msgpack form, the one blobs and records store: ``periodic`` as a list of
    ``{"dim", "low", "high"}`` sorted by dim (``[]`` for none), ``bandwidth`` a float, a list or "cv"."""
    checked = check_params(params)
    periodic = checked["periodic"] or {}
    return {**checked, "periodic": [{"dim": d, "low": lo, "high": hi} for d, (lo, hi) in periodic.items()]}


def decode_params(encoded: Mapping) -> dict:
    """Constructor parameters from the form ``encode_params`` gives; ValueError naming what is malformed."""
    if not isinstance(encoded, Mapping):
        raise ValueError(f"model parameters must be a mapping, got {type(encoded).__name__}")
    periodic = encoded.get("periodic")
    if not isinstance(periodic, list):
        raise ValueError(f"periodic must be a list of {{'dim', 'low', 'high'}} objects, got {periodic!r}")
    bounds = {}
    for item in periodic:
        if not isinstance(item, Mapping) or set(item) != {"dim", "low", "high"}:
            raise ValueError(f"periodic entries must be {{'dim', 'low', 'high'}} objects, got {item!r}")
        _check_dim(item["dim"])
        if item["dim"] in bounds:
            raise ValueError(f"periodic names dimension {item['dim']} twice")
        bounds[item["dim"]] = (item["low"], item["high"])
    return check_params({**encoded, "periodic": bounds or None})


# ---------------------------------------------------------------------------------------------- the model


class HybridModel:
    """The joint model ``p(x', m' | x, m) = p(x' | x, m') p(m' | x, m)`` learned from demonstrations.

    The constructor's defaults are the paper's settings (shared/training.py names them the "paper" preset).

    Parameters
    ----------
    bandwidth : float, array (d,) or "cv"
        Kernel standard deviation per state dimension (used for both halves of the state model's joint
        (x', x) and for the mode model), or "cv" to pick it per density by held-out log-likelihood.
    nu : float in (0, 1]
        Weight of the error margin σ in the LP.
    solver : "auto" | "dense" | "colgen" | "columns" | "interior"
        How each LP is solved (``LPDensity``); "interior" keeps the interior-point optimum (no crossover), as the
        authors' MOSEK call does.
    periodic : {dim: (low, high)} or None
        Periodic state dimensions (e.g. yaw on [-π, π)).
    mode_pooling : float in [0, 1]
        Weight of the pooled decision rule p(m'|x) mixed into p(m'|x, m) (see ``ModeModel``); 0 = the paper.
    mode_density : "lp" | "kernel"
        Estimator of the mode model's densities p(x | m, m'): "lp" is Eq. 9 (the paper; sparse), "kernel" keeps
        a kernel on every decision pose at equal weight, which follows the places where the operator's choice
        changes more closely than the CDF fit does (README "Hexapod"). The state model is always Eq. 9.
    state_moves : "absolute" | "displacement"
        How the state model predicts from its mixture (see ``StateModel``): "absolute" (the paper) predicts the
        demonstrated end poses, "displacement" the demonstrated moves applied to the particle's own pose.
    initial_mode : int or None
        The mode every demonstration starts in before its first command (C[-1], e.g. the hexapod's HS at
        rest): its first decision then counts too. None: unknown, first decisions are not used.
    """

    def __init__(
        self,
        bandwidth=0.05,
        nu: float = 0.01,
        solver: str = "auto",
        periodic: Periodic | None = None,
        mode_pooling: float = 0.0,
        mode_density: str = "lp",
        initial_mode: int | None = None,
        state_moves: str = "absolute",
    ):
        self.bandwidth = bandwidth
        self.nu = nu
        self.solver = solver
        self.periodic = periodic
        self.mode_pooling = mode_pooling
        self.mode_density = mode_density
        self.initial_mode = initial_mode
        self.state_moves = state_moves

    def get_params(self, deep: bool = True) -> dict:
        """The constructor's parameters as stored (scikit-learn's convention; there are no sub-estimators)."""
        return {name: getattr(self, name) for name in PARAM_NAMES}

    @classmethod
    def from_parts(cls, *, state: StateModel, mode: ModeModel, metadata: Mapping | None = None,
                   **params) -> "HybridModel":
        """A fitted model from fitted parts and the parameters they were fitted with (keywords of
        ``__init__``), as the blob decoder and tests assemble one; ValueError when the parts disagree with
        each other or with the parameters."""
        unknown = sorted(set(params) - set(PARAM_NAMES))
        if unknown:
            raise ValueError(f"unknown model parameter(s) {unknown}; expected some of {list(PARAM_NAMES)}")
        model = cls(**params)
        checked = check_params(model.get_params())
        n_dims, modes = state.n_dims_, mode.modes_.tolist()
        if mode.n_dims_ != n_dims:
            raise ValueError(f"the state model has {n_dims} dimensions, the mode model {mode.n_dims_}")
        model._check_against_data(checked, n_dims, modes)
        periodic = checked["periodic"] or {}
        if {d: tuple(map(float, b)) for d, b in state.periodic_.items()} != periodic:
            raise ValueError(f"the state model's periodic dimensions {state.periodic_} differ from periodic={periodic}")
        if not set(state.modes_.tolist()) <= set(modes):
            raise ValueError(f"the state model's modes {state.modes_.tolist()} are not all among the mode "
                             f"model's {modes}")
        if mode.pooling_ != checked["mode_pooling"]:
            raise ValueError(f"the mode model's pooling {mode.pooling_} differs from "
                             f"mode_pooling={checked['mode_pooling']}")
        model._set_parts(state, mode, dict(metadata or {}))
        return model

    def _set_parts(self, state: StateModel, mode: ModeModel, metadata: dict) -> None:
        self.modes_ = np.array(mode.modes_, dtype=int)
        self.n_dims_ = state.n_dims_
        self.periodic_ = dict(state.periodic_)
        self.state = state
        self.mode = mode
        self.metadata_ = metadata

    def _check_against_data(self, params: dict, n_dims: int, labels: Sequence[int]) -> None:
        """The checks of the parameters that need the state's dimensions and the mode set."""
        for dim in params["periodic"] or {}:
            if not dim < n_dims:
                raise ValueError(f"periodic dimension {dim} is outside the state's {n_dims} dimensions")
        if not isinstance(params["bandwidth"], str):
            self._state_dims_bandwidth(n_dims)
        if params["initial_mode"] is not None and params["initial_mode"] not in labels:
            raise ValueError(f"initial_mode {params['initial_mode']} is not one of the modes {list(labels)}")

    # ------------------------------------------------------------------ fitting
    def fit(self, demonstrations, modes: Sequence[int] | None = None, progress: Progress | None = None):
        """Fit both models from demonstrations ``[(Z (n, d), C (n,)), ...]`` (see the module docstring). A row of
        Z that is NaN is a step without measurement: its decision and the moves into and out of it are not
        learned, the modes around it still are (C is the robot's own account of what it executed).

        ``modes`` is the full mode set (default: the labels seen); ``progress(done, total)`` is called after
        each density is fitted.
        """
        params = check_params(self.get_params())
        demos, n_dims = self._validate(demonstrations)
        labels = self._mode_set(demos, modes)
        self._check_against_data(params, n_dims, labels)
        periodic = params["periodic"] or {}
        initial_mode = params["initial_mode"]
        index = {m: k for k, m in enumerate(labels)}

        moves: dict[int, list[np.ndarray]] = {}
        decisions: dict[tuple[int, int], list[np.ndarray]] = {}
        for Z, C in demos:
            measured = ~np.isnan(Z[:, 0])
            for t in np.flatnonzero(measured[:-1] & measured[1:]):  # a move is known when both ends were measured
                moves.setdefault(int(C[t]), []).append(np.concatenate([Z[t + 1], Z[t]]))
        for Z, C in demos:
            previous = [initial_mode] + [int(c) for c in C[:-1]]
            for t in np.flatnonzero(~np.isnan(Z[:, 0])):
                # A mode that never drove an observed move cannot be imitated; C[-1] may be unknown.
                if previous[t] is not None and int(C[t]) in moves:
                    decisions.setdefault((int(previous[t]), int(C[t])), []).append(Z[t])
        if not moves:
            raise ValueError("demonstrations contain no move (every demonstration needs at least 2 poses)")
        if not decisions:
            raise ValueError("demonstrations contain no mode decision after the first step (need ≥ 2 poses each)")

        joint_periodic = _tile_periodic(periodic, n_dims)
        h_state, h_mode = self._resolve_bandwidths(n_dims, moves, decisions, joint_periodic, periodic)
        total, done = len(moves) + len(decisions), 0
        metadata: dict[str, dict] = {}
        state_mixtures: dict[int, KernelMixture] = {}
        for m in sorted(moves):
            Y = np.array(moves[m])
            state_mixtures[m], metadata[f"state/{m}"] = _fit_mixture(
                Y, self._density_bandwidth(Y, h_state, joint_periodic), self.nu, self.solver, joint_periodic
            )
            done += 1
            if progress:
                progress(done, total)
        counts = np.zeros((len(labels), len(labels)))
        mode_mixtures: dict[tuple[int, int], KernelMixture] = {}
        for (l, m) in sorted(decisions):
            counts[index[l], index[m]] = len(decisions[(l, m)])
            Y = np.array(decisions[(l, m)])
            mode_mixtures[(l, m)], metadata[f"mode/{l}->{m}"] = _fit_mixture(
                Y, self._density_bandwidth(Y, h_mode, periodic), self.nu, self.solver, periodic, self.mode_density
            )
            done += 1
            if progress:
                progress(done, total)

        self._set_parts(
            StateModel(state_mixtures, n_dims, periodic, moves=params["state_moves"]),
            ModeModel(np.array(labels, dtype=int), counts, mode_mixtures, n_dims, pooling=params["mode_pooling"]),
            {
                "densities": metadata,
                "n_demonstrations": len(demos),
                "n_observations": int(sum(np.count_nonzero(~np.isnan(Z[:, 0])) for Z, _ in demos)),
                "bandwidth_state": np.ravel(h_state).tolist(),  # per density: see densities[...]["bandwidth"]
                "bandwidth_mode": np.ravel(h_mode).tolist(),
            },
        )
        return self

    @staticmethod
    def _validate(demonstrations):
        if demonstrations is None or len(demonstrations) == 0:
            raise ValueError("need at least one demonstration")
        demos, n_dims = [], None
        for i, demo in enumerate(demonstrations):
            if len(demo) != 2:
                raise ValueError(f"demonstration {i} must be a pair (observations, modes)")
            Z = np.asarray(demo[0], dtype=float)
            C = np.asarray(demo[1])
            if Z.ndim == 1:
                Z = Z[:, None]
            if Z.ndim != 2 or C.ndim != 1 or len(Z) != len(C):
                raise ValueError(
                    f"demonstration {i}: observations must be (n, d) and modes (n,), got {Z.shape} and {C.shape}"
                )
            if np.any(np.isinf(Z)):
                raise ValueError(f"demonstration {i}: observations contain inf")
            if np.any(np.isnan(Z).any(axis=1) != np.isnan(Z).all(axis=1)):
                raise ValueError(f"demonstration {i}: a pose is NaN in every dimension (not measured) or in none")
            if C.size and not (np.issubdtype(C.dtype, np.integer) or (
                np.issubdtype(C.dtype, np.floating) and np.all(np.isfinite(C)) and np.all(C == np.round(C))
            )):
                raise ValueError(f"demonstration {i}: mode labels must be integers, got {C.dtype}")
            if n_dims is None:
                n_dims = Z.shape[1]
            elif Z.shape[1] != n_dims:
                raise ValueError(f"demonstration {i} has {Z.shape[1]} state dimensions, the first has {n_dims}")
            demos.append((Z, C.astype(int)))
        return demos, n_dims

    @staticmethod
    def _mode_set(demos, modes) -> list[int]:
        seen = sorted({int(c) for _, C in demos for c in C})
        labels = seen if modes is None else [int(m) for m in modes]
        if len(set(labels)) != len(labels):
            raise ValueError(f"modes must be distinct, got {labels}")
        if HELP in labels:
            raise ValueError(f"mode {HELP} is reserved for 'call for help' and cannot be learned")
        unknown = sorted(set(seen) - set(labels))
        if unknown:
            raise ValueError(f"demonstrations use mode labels {unknown} that are not in modes={labels}")
        return labels

    def _state_dims_bandwidth(self, n_dims: int) -> np.ndarray:
        h = np.asarray(self.bandwidth, dtype=float)
        if h.ndim == 0:
            h = np.full(n_dims, float(h))
        if h.shape != (n_dims,):
            raise ValueError(f"bandwidth must be a scalar, 'cv' or an array of {n_dims} values, got {h.shape}")
        return h

    def _density_bandwidth(self, Y: np.ndarray, pooled: np.ndarray, periodic: Periodic):
        """With "cv", a density with enough samples (and spread in every dimension) gets its own
        cross-validated width — the widths then follow each training set's own spread, e.g. wide along a
        corridor for scattered heading corrections, narrow for a switch made at one place; otherwise
        ``pooled``."""
        if not isinstance(self.bandwidth, str) or len(Y) < MIN_CV_SAMPLES:
            return pooled
        try:
            scott_bandwidth(Y, periodic or None)
        except ValueError:  # a dimension without spread: no width of its own can be chosen
            return pooled
        return "cv"

    def _resolve_bandwidths(self, n_dims, moves, decisions, joint_periodic, periodic):
        """Kernel widths of the state densities (joint (x', x), 2d values) and of the mode densities (d values).

        With "cv", these are chosen by held-out log-likelihood on the pooled training sets (all moves; all
        decision poses): the width of every density too small to cross-validate on its own.
        """
        if not isinstance(self.bandwidth, str):
            h = self._state_dims_bandwidth(n_dims)
            return np.tile(h, 2), h
        pooled_moves = np.concatenate([np.array(v) for v in moves.values()])
        pooled_poses = np.concatenate([np.array(v) for v in decisions.values()])
        if len(pooled_moves) < 4 or len(pooled_poses) < 4:
            raise ValueError("bandwidth='cv' needs at least 4 moves and 4 decisions in the demonstrations")
        cv = dict(bandwidth="cv", nu=self.nu, solver=self.solver)
        h_state = LPDensity(**cv, periodic=joint_periodic or None).fit(pooled_moves).bandwidth_
        if self.mode_density == "kernel":
            h_mode = cv_kernel_bandwidth(pooled_poses, periodic or None)
        else:
            h_mode = LPDensity(**cv, periodic=periodic or None).fit(pooled_poses).bandwidth_
        return np.asarray(h_state, dtype=float), np.asarray(h_mode, dtype=float)

    # ------------------------------------------------------------ serialisation
    def to_bytes(self) -> bytes:
        """msgpack blob with a schema version; arrays as raw little-endian bytes with dtype and shape; "hyper"
        holds the parameters as ``encode_params`` gives them."""
        payload = {
            "schema": SCHEMA,
            "version": SCHEMA_VERSION,
            "n_dims": self.n_dims_,
            "modes": self.modes_.tolist(),
            "hyper": encode_params(self.get_params()),
            "state": [[m, _pack_mixture(mix)] for m, mix in sorted(self.state.mixtures_.items())],
            "mode": {
                "counts": _pack_array(self.mode.counts_),
                "pairs": [[l, m, _pack_mixture(mix)] for (l, m), mix in sorted(self.mode.mixtures_.items())],
            },
            "metadata": self.metadata_,
        }
        return msgpack.packb(payload, use_bin_type=True)

    @classmethod
    def from_bytes(cls, blob: bytes, max_bytes: int = DEFAULT_MAX_BLOB_BYTES) -> "HybridModel":
        """Load and validate a blob from ``to_bytes`` (this version or an older one); anything malformed raises
        ValueError."""
        if not isinstance(blob, (bytes, bytearray, memoryview)):
            raise ValueError(f"model blob must be bytes, got {type(blob).__name__}")
        if len(blob) > max_bytes:
            raise ValueError(f"model blob is {len(blob)} bytes, over the {max_bytes}-byte cap")
        try:
            payload = msgpack.unpackb(bytes(blob), raw=False, strict_map_key=False)
        except Exception as exc:  # msgpack raises several types for truncated/corrupt input
            raise ValueError(f"model blob is not valid msgpack: {exc}") from None
        try:
            return cls._from_payload(payload)
        except ValueError:
            raise
        except (KeyError, TypeError, IndexError, AttributeError) as exc:
            raise ValueError(f"model blob is malformed: {type(exc).__name__}: {exc}") from None

    @classmethod
    def _from_payload(cls, payload) -> "HybridModel":
        if not isinstance(payload, dict) or payload.get("schema") != SCHEMA:
            raise ValueError(f"not a {SCHEMA} blob")
        if payload.get("version") not in READABLE_VERSIONS:
            raise ValueError(f"unsupported model schema version {payload.get('version')!r}, expected one of "
                             f"{READABLE_VERSIONS}")
        n_dims = payload["n_dims"]
        if isinstance(n_dims, bool) or not isinstance(n_dims, int) or n_dims < 1:
            raise ValueError(f"n_dims must be a positive integer, got {n_dims!r}")
        metadata = payload["metadata"]
        _check_plain(metadata, "metadata")
        if not isinstance(metadata, dict):
            raise ValueError(f"metadata must be a map, got {type(metadata).__name__}")
        if payload["version"] == 1:  # hyper lacked periodic (top level) and initial_mode (in the metadata)
            hyper = {"mode_pooling": 0.0, "mode_density": "lp", "state_moves": "absolute", **payload["hyper"],
                     "initial_mode": metadata.get("initial_mode"),
                     "periodic": [{"dim": d, "low": lo, "high": hi} for d, lo, hi in payload["periodic"]]}
            metadata = {key: value for key, value in metadata.items() if key not in PARAM_NAMES}
        else:
            hyper = payload["hyper"]
        params = decode_params(hyper)
        periodic = params["periodic"] or {}
        modes = [_mode_code(m, "modes") for m in payload["modes"]]
        if len(set(modes)) != len(modes) or HELP in modes:
            raise ValueError(f"modes must be distinct mode codes other than {HELP}, got {modes}")
        state = {}
        for m, raw in payload["state"]:
            m = _mode_code(m, "state model mode")
            if m in state:
                raise ValueError(f"state model names mode {m} twice")
            state[m] = _unpack_mixture(raw, 2 * n_dims, _tile_periodic(periodic, n_dims))
        counts = _unpack_array(payload["mode"]["counts"])
        if counts.shape != (len(modes), len(modes)) or np.any(counts < 0):
            raise ValueError(f"mode counts must be a non-negative {len(modes)}x{len(modes)} matrix")
        pairs = {}
        for l, m, raw in payload["mode"]["pairs"]:
            pair = (_mode_code(l, "mode density's previous mode"), _mode_code(m, "mode density's next mode"))
            if pair in pairs:
                raise ValueError(f"mode density {pair[0]}->{pair[1]} appears twice")
            pairs[pair] = _unpack_mixture(raw, n_dims, periodic)
        if not pairs or not state:
            raise ValueError("model blob has no densities")
        if not set(state) <= set(modes):
            raise ValueError(f"state model names modes {sorted(set(state) - set(modes))} outside the model's {modes}")
        observed = {(modes[i], modes[j]) for i, j in zip(*np.nonzero(counts))}
        if set(pairs) != observed:
            raise ValueError(f"mode densities {sorted(pairs)} do not match the observed transitions {sorted(observed)}")
        if not {m for _, m in pairs} <= set(state):
            raise ValueError("a mode the mode model can choose has no state model")
        return cls.from_parts(
            state=StateModel(state, n_dims, periodic, moves=params["state_moves"]),
            mode=ModeModel(np.array(modes, dtype=int), counts, pairs, n_dims, pooling=params["mode_pooling"]),
            metadata=metadata,
            **params,
        )


#: the parameters of ``HybridModel`` (its constructor's keywords), in order
PARAM_NAMES = tuple(inspect.signature(HybridModel.__init__).parameters)[1:]


def _mode_code(value, what: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ValueError(f"{what} must be an integer mode code, got {value!r}")
    return value


#: nesting allowed in a blob's metadata
_MAX_METADATA_DEPTH = 8


def _check_plain(value, where: str, depth: int = 0) -> None:
    """ValueError unless ``value`` is plain data (None, bool, int, finite float, str, lists, maps with str keys)."""
    if depth > _MAX_METADATA_DEPTH:
        raise ValueError(f"{where} is nested deeper than {_MAX_METADATA_DEPTH} levels")
    if isinstance(value, float) and not np.isfinite(value):
        raise ValueError(f"{where} contains NaN or inf")
    if isinstance(value, list):
        for i, item in enumerate(value):
            _check_plain(item, f"{where}[{i}]", depth + 1)
    elif isinstance(value, dict):
        for key, item in value.items():
            if not isinstance(key, str):
                raise ValueError(f"{where} has a non-string key {key!r}")
            _check_plain(item, f"{where}.{key}", depth + 1)
    elif value is not None and not isinstance(value, (bool, int, float, str)):
        raise ValueError(f"{where} holds a {type(value).__name__}, expected plain data")


_DTYPES = {"<f8", "<f4", "<i8"}


def _pack_array(a: np.ndarray) -> dict:
    a = np.ascontiguousarray(a, dtype="<f8")
    return {"dtype": a.dtype.str, "shape": list(a.shape), "data": a.tobytes()}


def _unpack_array(raw) -> np.ndarray:
    dtype, shape, data = raw["dtype"], raw["shape"], raw["data"]
    if dtype not in _DTYPES:
        raise ValueError(f"array dtype {dtype!r} is not one of {sorted(_DTYPES)}")
    if not isinstance(shape, list) or not all(isinstance(s, int) and s >= 0 for s in shape):
        raise ValueError(f"array shape must be a list of non-negative integers, got {shape!r}")
    if not isinstance(data, bytes) or len(data) != int(np.prod(shape)) * np.dtype(dtype).itemsize:
        raise ValueError(f"array data does not match its shape {shape} and dtype {dtype}")
    array = np.frombuffer(data, dtype=dtype).reshape(shape).astype(float)
    if not np.all(np.isfinite(array)):
        raise ValueError("array contains NaN or inf")
    return array


def _pack_mixture(mix: KernelMixture) -> dict:
    return {"centers": _pack_array(mix.centers), "weights": _pack_array(mix.weights), "bandwidth": _pack_array(mix.bandwidth)}


def _unpack_mixture(raw, n_dims: int, periodic: Periodic) -> KernelMixture:
    centers, weights, bandwidth = (_unpack_array(raw[k]) for k in ("centers", "weights", "bandwidth"))
    if centers.ndim != 2 or centers.shape[1] != n_dims or centers.shape[0] == 0:
        raise ValueError(f"mixture centers must be (S, {n_dims}) with S ≥ 1, got {centers.shape}")
    if weights.shape != (centers.shape[0],) or np.any(weights < 0) or abs(weights.sum() - 1) > 1e-6:
        raise ValueError("mixture weights must be non-negative, one per center, and sum to 1")
    if bandwidth.shape != (n_dims,) or np.any(bandwidth <= 0):
        raise ValueError(f"mixture bandwidth must be {n_dims} positive values")
    return KernelMixture(centers, weights, bandwidth, dict(periodic))

"""Particle-filter imitation (paper §3.3, Algorithms 1–3): track the state, predict the next mode, call for help.

    from shared.filter import ParticleFilter, GaussianMeasurement
    pf = ParticleFilter(model, GaussianMeasurement(std=0.05), n_particles=200, rng=0)
    pf.reset(z0, m0)                 # particles around the first observation, all in the known mode m0
    decision = pf.step(z)            # decision.mode: the command to execute now (-1: call for help)

Time convention (that of ``shared.models``): a particle ``(x, m)`` is "at x, having arrived under mode m".
``reset(z0, m0)`` spreads the prior around ``z0`` in mode ``m0`` (the mode the robot arrived under, C[-1]).
Step t consumes ``z_t``, the measurement of the current pose x_t (so the first step after ``reset`` is given
``z_0`` again, or a fresh reading of the same pose), and

1. corrects and resamples (Algorithms 1–2): ``w ∝ p(z_t | x_t^i)``, low-variance resampling;
2. propagates every particle: ``m' ~ p(m' | x_t^i, m^i)`` (the decision at x_t) and ``x' ~ p(x' | x_t^i, m')``
   (the move that decision drives); the particles then hold the predicted ``p(X_{t+1}, M | I_t)``;
3. returns the majority of the propagated modes ``m'``: the command C[t] to execute at x_t, which drives
   x_t -> x_{t+1}. Counting the *propagated* modes is Eq. 6; counting the corrected ones would lag a step.

When fewer than ``help_threshold`` of the particles agree (paper §5.2: 25 %), the decision is ``-1`` (call
for help). That ends the task (Eq. 2: no mode is admissible after ∅): every later ``step`` returns the same
help decision without touching the particles, until ``reset``.

Propagation strategies (``propagation=``):

* ``"importance"`` — Algorithm 3 as written: per particle, N_q candidate states uniform in the ball
  B_η(x) (periodic dims wrapped), N_q candidate modes from the transition matrix T[m, ·], importance
  ``p(m̃|x, m)·p(x̃|x, m̃)``, keep the argmax. Evaluated in the log domain, so the argmax stays meaningful when
  no candidate lands inside a narrow peak; p(m̃|x, m) is taken as its numerator ``T[m, m̃]·p(x | m, m̃)`` from
  the mode model's mixtures (the normaliser is the same for all candidates of a particle). Backends "numba"
  (default; numba is imported only then) and "numpy" choose identical candidates; both drop, per particle,
  the components whose K1 weight is below 1e-6 of its largest. Keeping the argmax makes every particle take
  its most likely move, so the cloud loses the process noise and is over-confident.
* ``"sample"`` (default) — exact draws: m' from p(m'|x, m), then x' from the mixture p(x'|x, m')
  (``StateModel.sample``). No tuning radius and no candidate budget.
* ``"rao-blackwell"`` — each particle keeps a distribution α over the mode it arrived under instead of a
  sampled mode. The predicted next-mode distribution ``β(m') = Σ_m α(m) p(m'|x, m)`` is exact per particle,
  Eq. 6 is the particles' average of β, the state moves by x' ~ Σ β(m') p(x'|x, m') and α is updated by
  Bayes with the move: ``α'(m') ∝ β(m') p(x'|x, m')``. The discrete mode is marginalised exactly given each
  particle's state path; only the state is sampled.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from scipy.special import logsumexp

from shared.models import HELP_MODE

try:  # only the "numba" backend of the importance propagation needs it
    import numba

    _njit = numba.njit
except ImportError:  # numba is a dependency of mimic, but the numpy backend works without it
    numba = None

    def _njit(**_options):
        return lambda function: function  # keeps the module importable; backend="numba" is refused
PROPAGATIONS = ("importance", "sample", "rao-blackwell")
BACKENDS = ("numba", "numpy")
#: per particle, K1 weights below this fraction of the largest are dropped (never changed a decision)
K1_RELATIVE_CUT = 1e-6
#: log-sum-exp terms below 1e-9 of the largest are skipped (relative error < S·1e-9): most of a mixture's
#: components are that far from any one point, and exp is the costliest operation of a step (it also avoids
#: denormal exp results, which make exp several times slower)
_EXP_FLOOR = float(np.log(1e-9))
_LOG_SQRT_2PI = 0.5 * np.log(2.0 * np.pi)


# ------------------------------------------------------------------------------------------------ resampling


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


# ------------------------------------------------------------------------------------------ measurement model


class GaussianMeasurement:
    """``p(z|x) = (1 − ε)·Π_d N(z_d; x_d, std_d²) + ε·Π_d N(z_d; c_d, outlier_std_d²)``.

    The outlier component (a sensor that sometimes returns ``c`` regardless of the pose) is the one of the
    authors' 1-D code: ε = 0.05, c = 0, outlier std 0.001, std 0.05 (both standard deviations, as in
    ``normpdf``). Residuals on periodic dimensions are wrapped to ``[−P/2, P/2)``. ``outlier_weight=0`` gives
    a plain diagonal Gaussian.
    """

    def __init__(self, std=0.05, outlier_weight=0.05, outlier_center=0.0, outlier_std=0.001, periodic=None):
        self.std = std
        self.outlier_weight = outlier_weight
        self.outlier_center = outlier_center
        self.outlier_std = outlier_std
        self.periodic = periodic

    def _parameters(self, n_dims: int):
        std = np.broadcast_to(np.asarray(self.std, dtype=float), (n_dims,))
        out_std = np.broadcast_to(np.asarray(self.outlier_std, dtype=float), (n_dims,))
        center = np.broadcast_to(np.asarray(self.outlier_center, dtype=float), (n_dims,))
        eps = float(self.outlier_weight)
        if not (np.all(std > 0) and np.all(out_std > 0) and np.all(np.isfinite(center)) and 0.0 <= eps < 1.0):
            raise ValueError(
                "measurement model needs positive std and outlier_std, a finite outlier_center and "
                f"0 <= outlier_weight < 1; got std={self.std}, outlier_std={self.outlier_std}, "
                f"outlier_center={self.outlier_center}, outlier_weight={self.outlier_weight}"
            )
        return std, out_std, center, eps

    def _residual(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        r = a - b
        for dim, (low, high) in (self.periodic or {}).items():
            period = high - low
            r[..., dim] -= period * np.floor(r[..., dim] / period + 0.5)
        return r

    def logpdf(self, z, X) -> np.ndarray:
        """``log p(z | x_i)`` for one measurement z (d,) and particle states X (Np, d) -> (Np,)."""
        X = np.atleast_2d(np.asarray(X, dtype=float))
        z = np.asarray(z, dtype=float).reshape(-1)
        if z.shape != (X.shape[1],) or not np.all(np.isfinite(z)):
            raise ValueError(f"measurement must be {X.shape[1]} finite numbers, got {z.tolist()}")
        std, out_std, center, eps = self._parameters(X.shape[1])
        r = self._residual(z[None, :], X) / std
        log_main = -0.5 * np.sum(r * r, axis=1) - np.sum(np.log(std)) - X.shape[1] * _LOG_SQRT_2PI
        if eps == 0.0:
            return log_main
        ro = self._residual(z, center) / out_std
        log_outlier = -0.5 * np.sum(ro * ro) - np.sum(np.log(out_std)) - X.shape[1] * _LOG_SQRT_2PI
        return np.logaddexp(np.log1p(-eps) + log_main, np.log(eps) + log_outlier)

    def sample(self, x, rng: np.random.Generator) -> np.ndarray:
        """One measurement of the true state x (d,): an outlier with probability ε, else x plus Gaussian noise."""
        x = np.asarray(x, dtype=float).reshape(-1)
        std, out_std, center, eps = self._parameters(x.size)
        outlier = rng.random() < eps
        noise = rng.standard_normal(x.size)
        z = center + out_std * noise if outlier else x + std * noise
        return _wrap(z, *_period_table(self.periodic, x.size))


# --------------------------------------------------------------------------------------------------- helpers


def _period_table(periodic, n_dims: int) -> tuple[np.ndarray, np.ndarray]:
    """(periods, lows), each (d,): period and lower bound of every dimension; period 0 = not periodic."""
    periods, lows = np.zeros(n_dims), np.zeros(n_dims)
    for dim, (low, high) in (periodic or {}).items():
        periods[int(dim)], lows[int(dim)] = high - low, low
    return periods, lows


def _wrap(X: np.ndarray, periods: np.ndarray, lows: np.ndarray) -> np.ndarray:
    """X with its periodic dims wrapped into [low, low + period)."""
    dims = np.flatnonzero(periods > 0)
    if dims.size:
        X = X.copy()
        X[..., dims] = lows[dims] + np.mod(X[..., dims] - lows[dims], periods[dims])
    return X


def _categorical(P: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Column index drawn from each row of P (n, K) (rows need not be normalised) with uniforms u (n,)."""
    cumulative = np.cumsum(P, axis=1)
    picks = (cumulative < u[:, None] * cumulative[:, -1:]).sum(axis=1)
    return np.minimum(picks, P.shape[1] - 1)


@dataclass(frozen=True)
class Decision:
    """What one filter step decided.

    mode          -- command to execute at the current pose (C[t]); -1 = call for help (terminal)
    probabilities -- (K,) predicted p(M = m | I_t) for the model's modes (Eq. 6), in ``modes`` order
    modes         -- (K,) mode labels of the columns of ``probabilities``
    majority      -- share of the particles (rao-blackwell: of the probability) held by the most likely mode
    help          -- True when the majority fell below the help threshold
    mean, spread  -- (d,) posterior mean and standard deviation of the current state x_t (after correction;
                     circular mean and circular std on periodic dims)
    """

    mode: int
    probabilities: np.ndarray
    modes: np.ndarray
    majority: float
    help: bool
    mean: np.ndarray
    spread: np.ndarray


def _segment_max(values: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Largest value of each segment offsets[j]..offsets[j+1] (-inf for empty ones)."""
    out = np.full(len(offsets) - 1, -np.inf)
    for j in np.flatnonzero(np.diff(offsets) > 0):
        out[j] = values[offsets[j]:offsets[j + 1]].max()
    return out


def _image_counts(h: np.ndarray, periods: np.ndarray) -> np.ndarray:
    """Images on each side needed for the wrapped Gaussian with std h (as ``shared.density``); 0 when the nearest
    image alone is exact to ~1e-12 (h < P/15) and for non-periodic dims."""
    h = np.asarray(h, dtype=float)
    wide = (periods > 0) & (h > periods / 15.0)
    counts = np.ceil(8.0 * h / np.where(periods > 0, periods, 1.0)) + 1
    return np.where(wide, counts, 0).astype(np.int64)


@dataclass(frozen=True)
class _PackedStateModel:
    """All modes' state-model mixtures in flat arrays, for the vectorised/numba importance kernels.

    Each mode's components are sorted by their x centre's first coordinate, so that the numba kernel can
    bound which of them can matter for a particle (see ``_nb_window``).
    """

    offsets: np.ndarray  # (K+1,) component range of each mode column (empty for modes without a state model)
    prev: np.ndarray  # (S_tot, d) centres of x
    next: np.ndarray  # (S_tot, d) centres of x'
    log_weights: np.ndarray  # (S_tot,)
    inv_h_prev: np.ndarray  # (K, d)
    inv_h_next: np.ndarray  # (K, d)
    images_prev: np.ndarray  # (K, d) wrapped-kernel images per side
    images_next: np.ndarray  # (K, d)
    log_norm_next: np.ndarray  # (K,) log normalisation of K2
    periods: np.ndarray  # (d,) 0 = not periodic

    @functools.cached_property
    def prev_t(self) -> np.ndarray:
        return np.ascontiguousarray(self.prev.T)

    @functools.cached_property
    def next_t(self) -> np.ndarray:
        return np.ascontiguousarray(self.next.T)

    @functools.cached_property
    def max_log_weights(self) -> np.ndarray:
        return _segment_max(self.log_weights, self.offsets)

    @classmethod
    def from_model(cls, model, periods: np.ndarray) -> "_PackedStateModel":
        d, K = int(model.n_dims_), len(model.modes_)
        with_state = {int(m) for m in model.state.modes_}
        prev, nxt, logw, offsets = [np.zeros((0, d))], [np.zeros((0, d))], [np.zeros(0)], [0]
        inv_h_prev, inv_h_next, log_norm = np.ones((K, d)), np.ones((K, d)), np.zeros(K)
        for k, m in enumerate(model.modes_):
            if int(m) in with_state:
                comp = model.state.components(int(m))
                order = np.argsort(np.asarray(comp["prev"])[:, 0], kind="stable")  # for the kernels' windows
                with np.errstate(divide="ignore"):
                    logw.append(np.log(np.asarray(comp["weights"], dtype=float))[order])
                prev.append(np.asarray(comp["prev"], dtype=float)[order])
                nxt.append(np.asarray(comp["next"], dtype=float)[order])
                inv_h_prev[k] = 1.0 / np.asarray(comp["h_prev"], dtype=float)
                inv_h_next[k] = 1.0 / np.asarray(comp["h_next"], dtype=float)
                log_norm[k] = np.sum(np.log(inv_h_next[k])) - d * _LOG_SQRT_2PI
            offsets.append(offsets[-1] + (len(logw[-1]) if int(m) in with_state else 0))
        return cls(
            np.array(offsets, dtype=np.int64),
            np.ascontiguousarray(np.concatenate(prev)),
            np.ascontiguousarray(np.concatenate(nxt)),
            np.concatenate(logw),
            inv_h_prev,
            inv_h_next,
            _image_counts(1.0 / inv_h_prev, periods),
            _image_counts(1.0 / inv_h_next, periods),
            log_norm,
            np.ascontiguousarray(periods),
        )


@dataclass(frozen=True)
class _PackedModeModel:
    """The numerators ``T[l, k]·p(x | l, k)`` of the mode model (paper §3.2.2) in flat arrays, per pair (l, k).

    Importance only compares candidates of one particle, so the per-particle normaliser of p(m'|x, l) is not
    needed. A previous mode l never seen in the data has no T row (``seen[l]`` False): those particles use
    ``ModeModel.proba`` instead. Components are sorted by their first coordinate, as in ``_PackedStateModel``.
    """

    offsets: np.ndarray  # (K*K+1,) component range of pair p = l*K + k
    centers: np.ndarray  # (S_tot, d)
    log_coef: np.ndarray  # (S_tot,) log T[l, k] + log w_s + log kernel normalisation
    inv_h: np.ndarray  # (K*K, d)
    images: np.ndarray  # (K*K, d)
    seen: np.ndarray  # (K,) rows of T with data
    periods: np.ndarray  # (d,)

    @functools.cached_property
    def centers_t(self) -> np.ndarray:
        return np.ascontiguousarray(self.centers.T)

    @functools.cached_property
    def max_log_coef(self) -> np.ndarray:
        return _segment_max(self.log_coef, self.offsets)

    @classmethod
    def from_model(cls, model, periods: np.ndarray) -> "_PackedModeModel":
        modes, d = model.modes_, int(model.n_dims_)
        T = np.asarray(model.mode.transition_, dtype=float)
        K = len(modes)
        centers, log_coef, offsets = [np.zeros((0, d))], [np.zeros(0)], [0]
        inv_h = np.ones((K * K, d))
        for l in range(K):
            for k in range(K):
                mixture = model.mode.mixtures_.get((int(modes[l]), int(modes[k]))) if T[l, k] > 0 else None
                if mixture is not None:
                    h = np.asarray(mixture.bandwidth, dtype=float)
                    inv_h[l * K + k] = 1.0 / h
                    with np.errstate(divide="ignore"):
                        log_w = np.log(np.asarray(mixture.weights, dtype=float))
                    order = np.argsort(np.asarray(mixture.centers)[:, 0], kind="stable")
                    centers.append(np.asarray(mixture.centers, dtype=float)[order])
                    log_coef.append((np.log(T[l, k]) + log_w - np.sum(np.log(h)) - d * _LOG_SQRT_2PI)[order])
                offsets.append(offsets[-1] + (len(centers[-1]) if mixture is not None else 0))
        return cls(np.array(offsets, dtype=np.int64), np.ascontiguousarray(np.concatenate(centers)),
                   np.concatenate(log_coef), inv_h, _image_counts(1.0 / inv_h, periods), T.sum(axis=1) > 0,
                   np.ascontiguousarray(periods))


def _min_image(diff: np.ndarray, periods: np.ndarray) -> np.ndarray:
    """Differences on periodic dims mapped to their nearest image, in place."""
    dims = np.flatnonzero(periods > 0)
    if dims.size:
        diff[..., dims] -= periods[dims] * np.floor(diff[..., dims] / periods[dims] + 0.5)
    return diff


def _log_kernel(diff: np.ndarray, inv_h: np.ndarray, periods: np.ndarray, images: np.ndarray) -> np.ndarray:
    """Unnormalised log product kernel ``-½ Σ_d (δ_d / h_d)²`` of differences (..., d), with wrapped images.

    Periodic differences must come from wrapped values (|δ| < period), as every state here is.
    """
    diff = _min_image(diff, periods)
    out = np.zeros(diff.shape[:-1])
    for c in range(diff.shape[-1]):  # same order of operations as the numba kernel
        out += (-0.5 * inv_h[c] * inv_h[c]) * (diff[..., c] * diff[..., c])
    for c in np.flatnonzero(images > 0):
        extra = np.zeros(diff.shape[:-1])
        for j in range(1, images[c] + 1):
            for sign in (-1.0, 1.0):
                shifted = diff[..., c] + sign * j * periods[c]
                extra += np.exp(-0.5 * (shifted * shifted - diff[..., c] * diff[..., c]) * (inv_h[c] * inv_h[c]))
        out += np.log1p(extra)
    return out


def _log_state_term_numpy(packed: _PackedStateModel, X, cand_x, cand_k, block: int = 8192) -> np.ndarray:
    """(Np, Nq) ``log p(x̃ | x_i, m̃)`` for every candidate, vectorised per mode (pure numpy reference path)."""
    out = np.full(cand_k.shape, -np.inf)
    log_cut = np.log(K1_RELATIVE_CUT)
    for k in range(len(packed.offsets) - 1):
        lo, hi = packed.offsets[k], packed.offsets[k + 1]
        rows, cols = np.nonzero(cand_k == k)
        if hi == lo or rows.size == 0:
            continue
        particles, pair_particle = np.unique(rows, return_inverse=True)
        diff = X[particles, None, :] - packed.prev[None, lo:hi, :]
        log_a = packed.log_weights[lo:hi] + _log_kernel(diff, packed.inv_h_prev[k], packed.periods,
                                                         packed.images_prev[k])  # (n_i, S_k)
        top = log_a.max(axis=1, keepdims=True)
        kept = log_a >= top + log_cut
        total = np.sum(np.where(kept, np.exp(log_a - top), 0.0), axis=1, keepdims=True)
        log_a = np.where(kept, log_a - (top + np.log(total)), -np.inf)
        for start in range(0, rows.size, block):
            sl = slice(start, start + block)
            pr = pair_particle[sl]
            diff = cand_x[rows[sl], cols[sl], None, :] - packed.next[None, lo:hi, :]
            arg = log_a[pr] + _log_kernel(diff, packed.inv_h_next[k], packed.periods, packed.images_next[k])
            top_q = arg.max(axis=1, keepdims=True)
            gap = np.where(kept[pr], arg - top_q, -np.inf)
            terms = np.where(gap > _EXP_FLOOR, np.exp(np.maximum(gap, _EXP_FLOOR)), 0.0)
            out[rows[sl], cols[sl]] = top_q[:, 0] + np.log(terms.sum(axis=1)) + packed.log_norm_next[k]
    return out


def _log_mode_term_numpy(packed: _PackedModeModel, X, columns, needed) -> np.ndarray:
    """(Np, K) ``log T[l_i, k] + log p(x_i | l_i, k)`` where ``needed`` (Np, K) is True, else -inf."""
    K = len(packed.seen)
    out = np.full(needed.shape, -np.inf)
    for l in range(K):
        for k in range(K):
            lo, hi = packed.offsets[l * K + k], packed.offsets[l * K + k + 1]
            rows = np.flatnonzero((columns == l) & needed[:, k])
            if hi == lo or rows.size == 0:
                continue
            diff = X[rows, None, :] - packed.centers[None, lo:hi, :]
            arg = packed.log_coef[lo:hi] + _log_kernel(diff, packed.inv_h[l * K + k], packed.periods,
                                                       packed.images[l * K + k])
            top = arg.max(axis=1, keepdims=True)
            gap = arg - top
            terms = np.where(gap > _EXP_FLOOR, np.exp(np.maximum(gap, _EXP_FLOOR)), 0.0)
            out[rows, k] = top[:, 0] + np.log(terms.sum(axis=1))
    return out


# Numba versions of the two importance terms: same maths as the numpy ones, as loops. The squared distances of
# one particle to all components of a mode are accumulated dimension by dimension over transposed (d, S)
# centres, so the inner loop is contiguous and vectorises; exp is only evaluated for terms within
# ``exp_floor`` of the largest. Compiled on first use and cached on disk (cache=True).


@_njit(cache=True, fastmath=True)
def _nb_log_kernels(x, centers_t, lo, hi, inv_h, periods, images, out):
    """out[: hi-lo] = unnormalised log product kernel between x (d,) and centres lo..hi (columns of (d, S))."""
    n = hi - lo
    out[:n] = 0.0
    for c in range(x.size):
        xc, ih, period = x[c], -0.5 * inv_h[c] * inv_h[c], periods[c]
        row = centers_t[c, lo:hi]
        if period > 0:
            half = 0.5 * period
            for s in range(n):
                diff = xc - row[s]  # both wrapped into [low, high): one period corrects it
                diff = diff - period if diff >= half else (diff + period if diff < -half else diff)
                out[s] += ih * (diff * diff)
        else:
            for s in range(n):
                diff = xc - row[s]
                out[s] += ih * (diff * diff)
    for c in range(x.size):
        if images[c] == 0:
            continue
        period, ih2 = periods[c], inv_h[c] * inv_h[c]
        for s in range(n):
            diff = x[c] - centers_t[c, lo + s]
            diff -= period * np.floor(diff / period + 0.5)
            extra = 0.0
            for j in range(1, images[c] + 1):
                for sign in (-1.0, 1.0):
                    shifted = diff + sign * j * period
                    extra += np.exp(-0.5 * (shifted * shifted - diff * diff) * ih2)
            out[s] += np.log1p(extra)


@_njit(cache=True)
def _nb_window(x0, keys, lo, hi, log_top, log_bound, inv_h0, periodic):
    """Sub-range of the components lo..hi (sorted by first coordinate ``keys``) that can reach ``log_bound``.

    A component's log term is at most ``log_top − ½((x0 − key)·inv_h0)²`` (the other dimensions only
    lower it), so those with ``|x0 − key| > sqrt(2 (log_top − log_bound)) / inv_h0`` cannot. No pruning
    on a periodic first dimension.
    """
    if periodic or hi - lo < 16:
        return lo, hi
    slack = log_top - log_bound
    reach = np.sqrt(2.0 * slack) / inv_h0 if slack > 0 else 0.0
    return lo + np.searchsorted(keys[lo:hi], x0 - reach), lo + np.searchsorted(keys[lo:hi], x0 + reach, "right")


@_njit(cache=True)
def _nb_seed_top(x, centers_t, lo, hi, log_w, inv_h, periods, images, scratch):
    """Largest log term among the (up to) 4 components nearest to x in the first coordinate."""
    at = lo + np.searchsorted(centers_t[0, lo:hi], x[0])
    a, b = max(lo, at - 2), min(hi, at + 2)
    _nb_log_kernels(x, centers_t, a, b, inv_h, periods, images, scratch)
    top = -np.inf
    for s in range(b - a):
        top = max(top, scratch[s] + log_w[a + s])
    return top


@_njit(cache=True)
def _nb_log_state_term(X, parents, cand_x, cand_k, needed, offsets, prev_t, next_t, log_w, max_log_w,
                   inv_h_prev, inv_h_next, images_prev, images_next, log_norm_next, periods, log_cut,
                   exp_floor):
    n, q, d = cand_x.shape
    n_modes = offsets.size - 1
    width = 0
    for k in range(n_modes):
        width = max(width, offsets[k + 1] - offsets[k])
    out = np.full((n, q), -np.inf)
    log_a = np.empty(width)
    arg = np.empty(width)
    # per mode, the kept K1 components of the current parent: log weights and x' centres (d, kept)
    n_kept = np.zeros(n_modes, np.int64)
    kept_log_a = np.empty((n_modes, width))
    kept_next = np.empty((n_modes, d, width))
    done_for = np.full(n_modes, -1)
    for i in range(n):
        for k in range(n_modes):
            lo, hi = offsets[k], offsets[k + 1]
            if not needed[i, k] or hi == lo:
                continue
            if done_for[k] != parents[i]:  # copies of one resampled particle share its K1 weights
                done_for[k] = parents[i]
                # only components that can be kept (log_a >= top + log_cut) are evaluated
                top = _nb_seed_top(X[i], prev_t, lo, hi, log_w, inv_h_prev[k], periods, images_prev[k], log_a)
                a, b = _nb_window(X[i, 0], prev_t[0], lo, hi, max_log_w[k], top + log_cut, inv_h_prev[k, 0],
                              periods[0] > 0)
                _nb_log_kernels(X[i], prev_t, a, b, inv_h_prev[k], periods, images_prev[k], log_a)
                for s in range(b - a):
                    log_a[s] += log_w[a + s]
                    top = max(top, log_a[s])
                total = 0.0
                m = 0
                for s in range(b - a):
                    if log_a[s] >= top + log_cut:
                        total += np.exp(log_a[s] - top)
                        kept_log_a[k, m] = log_a[s]
                        for c in range(d):
                            kept_next[k, c, m] = next_t[c, a + s]
                        m += 1
                log_total = top + np.log(total)
                for r in range(m):
                    kept_log_a[k, r] -= log_total
                n_kept[k] = m
            wide = False
            for c in range(d):
                wide = wide or images_next[k, c] > 0
            for j in range(q):
                if cand_k[i, j] != k:
                    continue
                if wide:
                    _nb_log_kernels(cand_x[i, j], kept_next[k], 0, n_kept[k], inv_h_next[k], periods,
                                images_next[k], arg)
                else:  # the common case, written out: a few kept components, nearest images only
                    for r in range(n_kept[k]):
                        acc = 0.0
                        for c in range(d):
                            diff = cand_x[i, j, c] - kept_next[k, c, r]
                            if periods[c] > 0:
                                if diff >= 0.5 * periods[c]:
                                    diff -= periods[c]
                                elif diff < -0.5 * periods[c]:
                                    diff += periods[c]
                            acc += (-0.5 * inv_h_next[k, c] * inv_h_next[k, c]) * (diff * diff)
                        arg[r] = acc
                top_q = -np.inf
                for r in range(n_kept[k]):
                    arg[r] += kept_log_a[k, r]
                    top_q = max(top_q, arg[r])
                total_q = 0.0
                for r in range(n_kept[k]):
                    gap = arg[r] - top_q
                    if gap == 0.0:
                        total_q += 1.0
                    elif gap > exp_floor:
                        total_q += np.exp(gap)
                out[i, j] = top_q + np.log(total_q) + log_norm_next[k]
    return out


@_njit(cache=True)
def _nb_log_mode_term(X, parents, columns, needed, offsets, centers_t, log_coef, max_log_coef, inv_h, images,
                  periods, exp_floor):
    n, K = needed.shape
    width = 0
    for p in range(K * K):
        width = max(width, offsets[p + 1] - offsets[p])
    out = np.full((n, K), -np.inf)
    arg = np.empty(width)
    for i in range(n):
        for k in range(K):
            p = columns[i] * K + k
            lo, hi = offsets[p], offsets[p + 1]
            if not needed[i, k] or hi == lo:
                continue
            if i > 0 and parents[i] == parents[i - 1] and needed[i - 1, k]:
                out[i, k] = out[i - 1, k]  # a copy of the same resampled particle
                continue
            # only components within exp_floor of the largest term are evaluated
            top = _nb_seed_top(X[i], centers_t, lo, hi, log_coef, inv_h[p], periods, images[p], arg)
            a, b = _nb_window(X[i, 0], centers_t[0], lo, hi, max_log_coef[p], top + exp_floor, inv_h[p, 0],
                          periods[0] > 0)
            _nb_log_kernels(X[i], centers_t, a, b, inv_h[p], periods, images[p], arg)
            for s in range(b - a):
                arg[s] += log_coef[a + s]
                top = max(top, arg[s])
            total = 0.0
            for s in range(b - a):
                gap = arg[s] - top
                if gap == 0.0:
                    total += 1.0
                elif gap > exp_floor:
                    total += np.exp(gap)
            out[i, k] = top + np.log(total)
    return out



def _parents(parents, n: int) -> np.ndarray:
    return np.arange(n, dtype=np.int64) if parents is None else np.ascontiguousarray(parents, dtype=np.int64)


def _log_state_term_numba(packed: _PackedStateModel, X, cand_x, cand_k, parents=None) -> np.ndarray:
    """Numba path of ``_log_state_term_numpy``: skips the dropped components instead of masking them.

    ``parents`` (n,) marks rows that are copies of one particle (equal and adjacent values, as resampling
    yields): their K1 weights are computed once. None: every row is its own particle.
    """
    needed = np.zeros((len(X), len(packed.offsets) - 1), dtype=bool)
    needed[np.arange(len(X))[:, None], cand_k] = True
    return _nb_log_state_term(
        np.ascontiguousarray(X, dtype=np.float64),
        _parents(parents, len(X)),
        np.ascontiguousarray(cand_x, dtype=np.float64),
        np.ascontiguousarray(cand_k, dtype=np.int64),
        needed, packed.offsets, packed.prev_t, packed.next_t, packed.log_weights,
        packed.max_log_weights, packed.inv_h_prev,
        packed.inv_h_next, packed.images_prev, packed.images_next, packed.log_norm_next, packed.periods,
        float(np.log(K1_RELATIVE_CUT)), _EXP_FLOOR,
    )


def _log_mode_term_numba(packed: _PackedModeModel, X, columns, needed, parents=None) -> np.ndarray:
    """Numba path of ``_log_mode_term_numpy`` (``parents`` as for ``_log_state_term_numba``)."""
    return _nb_log_mode_term(
        np.ascontiguousarray(X, dtype=np.float64), _parents(parents, len(X)),
        np.ascontiguousarray(columns, dtype=np.int64), np.ascontiguousarray(needed), packed.offsets,
        packed.centers_t, packed.log_coef, packed.max_log_coef, packed.inv_h,
        packed.images, packed.periods, _EXP_FLOOR,
    )


# ----------------------------------------------------------------------------------------------------- filter


class ParticleFilter:
    """Particle filter with mode prediction (Algorithm 1) over a fitted ``HybridModel``.

    Parameters
    ----------
    model : fitted HybridModel (or an object with the same ``state``/``mode``/``modes_``/``n_dims_``)
    measurement_model : object with ``logpdf(z, X) -> (Np,)``, e.g. ``GaussianMeasurement``
    n_particles : N_p
    n_candidates : N_q, candidates per particle for ``propagation="importance"``
    radius : η of the ball B_η(x) (scalar or per dimension); None = every move seen in the model's
        components plus 3 kernel widths, per dimension
    propagation : "sample" (default), "importance" (Algorithm 3) or "rao-blackwell" — see the module docstring
    help_threshold : call for help when the majority share is below this (paper: 0.25)
    init_spread : std (scalar or (d,)) of the prior around z0; None = the measurement model's ``std``
    backend : "numba" or "numpy" for the importance kernel (identical choices)
    measurement_injection : fraction of the particles that each step, before the correction, are redrawn
        around the measurement (z + std·ε, the measurement model's ``std``): sensor resetting (Lenser &
        Veloso 2000; mixture MCL, Thrun et al. 2005 §8.3). A data-driven motion model predicts moves *seen
        in the demonstrations*; once the robot is off that tube no predicted particle lies near z and the
        cloud collapses on the least-bad one, far from the robot. The injected share keeps the filter on the
        robot. 0 (default) is Algorithm 1 as written.
    known_commands : when True, after each decision every particle takes the executed command as the mode it
        arrived under (the information vector I_t of §2.2 holds the executed modes). Needed when modes differ
        in something the state does not show (the hexapod's gait height): sampled modes that disagree with
        the executed one would otherwise survive every correction. False (default) is Algorithm 1 as written.
    rng : seed or numpy Generator; the same seed gives the same decisions
    """

    def __init__(
        self,
        model,
        measurement_model,
        n_particles: int = 200,
        n_candidates: int = 32,
        radius=None,
        propagation: str = "sample",
        help_threshold: float = 0.25,
        init_spread=None,
        backend: str = "numba",
        measurement_injection: float = 0.0,
        known_commands: bool = False,
        rng=None,
    ):
        self.model = model
        self.measurement_model = measurement_model
        self.n_particles = n_particles
        self.n_candidates = n_candidates
        self.radius = radius
        self.propagation = propagation
        self.help_threshold = help_threshold
        self.init_spread = init_spread
        self.backend = backend
        self.measurement_injection = measurement_injection
        self.known_commands = known_commands
        self.rng = rng

    # ------------------------------------------------------------------ set-up
    def _validate(self) -> None:
        if self.propagation not in PROPAGATIONS:
            raise ValueError(f"propagation must be one of {PROPAGATIONS}, got {self.propagation!r}")
        if self.backend not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}, got {self.backend!r}")
        if self.backend == "numba" and numba is None:
            raise ValueError("backend='numba' needs the numba package; install it or use backend='numpy'")
        for name in ("n_particles", "n_candidates"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        if not 0.0 <= float(self.help_threshold) <= 1.0:
            raise ValueError(f"help_threshold must lie in [0, 1], got {self.help_threshold}")
        if not 0.0 <= float(self.measurement_injection) < 1.0:
            raise ValueError(f"measurement_injection must lie in [0, 1), got {self.measurement_injection}")
        if self.measurement_injection > 0 and getattr(self.measurement_model, "std", None) is None:
            raise ValueError("measurement_injection needs a measurement model with a 'std' to draw around z")
        if not hasattr(self.model, "state") or not hasattr(self.model, "modes_"):
            raise ValueError("model must be a fitted HybridModel (no 'state'/'modes_' attributes found)")

    def _default_radius(self) -> np.ndarray:
        """Per-dimension η covering every move stored in the state model (centre x -> centre x') + 3 widths."""
        reach = np.zeros(self.n_dims_)
        for m in self.model.state.modes_:
            comp = self.model.state.components(int(m))
            move = _min_image(np.asarray(comp["next"]) - np.asarray(comp["prev"]), self._periods)
            reach = np.maximum(reach, np.abs(move).max(axis=0) + 3.0 * np.asarray(comp["h_next"]))
        return reach

    def reset(self, z0, m0: int) -> "ParticleFilter":
        """Spread N_p particles around the first observation z0, all in the known mode m0 (C[-1])."""
        self._validate()
        self.n_dims_ = int(self.model.n_dims_)
        self.modes_ = np.asarray(self.model.modes_, dtype=int)
        self._index = {int(m): k for k, m in enumerate(self.modes_)}
        if int(m0) not in self._index:
            raise ValueError(f"initial mode {m0} is not one of the model's modes {self.modes_.tolist()}")
        z0 = np.asarray(z0, dtype=float).reshape(-1)
        if z0.shape != (self.n_dims_,) or not np.all(np.isfinite(z0)):
            raise ValueError(f"z0 must be {self.n_dims_} finite numbers, got {z0.tolist()}")
        periodic = getattr(self.model, "periodic_", None)
        self._periods, self._lows = _period_table(periodic, self.n_dims_)
        spread = self.init_spread if self.init_spread is not None else getattr(self.measurement_model, "std", None)
        if spread is None:
            raise ValueError("init_spread is None and the measurement model has no 'std' to spread the prior with")
        spread = np.broadcast_to(np.asarray(spread, dtype=float), (self.n_dims_,))
        if not np.all(np.isfinite(spread) & (spread >= 0)):
            raise ValueError(f"init_spread must be non-negative and finite, got {spread.tolist()}")

        self.rng_ = np.random.default_rng(self.rng)
        n = int(self.n_particles)
        self.particles_ = _wrap(z0 + spread * self.rng_.standard_normal((n, self.n_dims_)), self._periods, self._lows)
        self.mode_columns_ = np.full(n, self._index[int(m0)], dtype=np.int64)
        self.mode_belief_ = np.zeros((n, len(self.modes_)))  # rao-blackwell's α, one row per particle
        self.mode_belief_[:, self._index[int(m0)]] = 1.0
        self.t_ = 0
        self.done_: Decision | None = None

        if self.propagation == "importance":
            radius = self._default_radius() if self.radius is None else self.radius
            self.radius_ = np.broadcast_to(np.asarray(radius, dtype=float), (self.n_dims_,)).copy()
            if not np.all(np.isfinite(self.radius_) & (self.radius_ > 0)):
                raise ValueError(f"radius must be positive and finite, got {self.radius_.tolist()}")
            self._packed = _PackedStateModel.from_model(self.model, self._periods)
            self._packed_mode = _PackedModeModel.from_model(self.model, self._periods)
            self._candidate_modes = self._candidate_mode_table()
        return self

    def _candidate_mode_table(self) -> np.ndarray:
        """Cumulative rows of T for drawing candidate modes; a row never seen in the data uses T's mean row,
        and the mode model's pooling mixes in the overall next-mode frequencies."""
        T = np.asarray(self.model.mode.transition_, dtype=float)
        seen = T.sum(axis=1) > 0
        table = np.where(seen[:, None], T, T[seen].mean(axis=0))
        pooling = getattr(self.model.mode, "pooling_", 0.0)
        if pooling > 0:  # the pooled rule's prior over next modes is their overall frequency
            counts = np.asarray(self.model.mode.counts_, dtype=float).sum(axis=0)
            table = (1.0 - pooling) * table + pooling * counts / counts.sum()
        table = table / table.sum(axis=1, keepdims=True)
        cumulative = np.cumsum(table, axis=1)
        cumulative[:, -1] = 1.0
        return cumulative

    # -------------------------------------------------------------------- step
    def step(self, z) -> Decision:
        """Consume z_t (measurement of the current pose) and return the command C[t] for that pose."""
        if not hasattr(self, "particles_"):
            raise ValueError("call reset(z0, m0) before step(z)")
        if self.done_ is not None:
            return self.done_
        if self.measurement_injection > 0:
            self._inject_around(z)
        log_w = self.measurement_model.logpdf(z, self.particles_)
        if log_w.shape != (len(self.particles_),) or not np.all(np.isfinite(log_w) | (log_w == -np.inf)):
            raise ValueError("measurement model must return one finite log-likelihood (or -inf) per particle")
        if np.all(log_w == -np.inf):
            log_w = np.zeros_like(log_w)  # the measurement rules out every particle: keep the prediction
        w = np.exp(log_w - logsumexp(log_w))
        mean, spread = self._moments(self.particles_, w)
        keep = low_variance_resample(w, self.rng_)
        X = self.particles_[keep]

        if self.propagation == "rao-blackwell":
            probabilities = self._propagate_rao_blackwell(X, self.mode_belief_[keep])
        else:
            columns = self.mode_columns_[keep]
            if self.propagation == "sample":
                self.particles_, self.mode_columns_ = self._propagate_sample(X, columns)
            else:
                self.particles_, self.mode_columns_ = self._propagate_importance(X, columns, keep)
            probabilities = np.bincount(self.mode_columns_, minlength=len(self.modes_)) / len(X)
        self.t_ += 1

        best = int(np.argmax(probabilities))
        majority = float(probabilities[best])
        call_help = majority < float(self.help_threshold)
        decision = Decision(
            mode=HELP_MODE if call_help else int(self.modes_[best]),
            probabilities=probabilities,
            modes=self.modes_,
            majority=majority,
            help=call_help,
            mean=mean,
            spread=spread,
        )
        if call_help:
            self.done_ = decision
        elif self.known_commands:
            self.mode_columns_[:] = best
            self.mode_belief_ = np.zeros_like(self.mode_belief_)
            self.mode_belief_[:, best] = 1.0
        return decision

    def _inject_around(self, z) -> None:
        """Redraw a share of the particles (chosen at random, keeping their modes) around the measurement z."""
        n = len(self.particles_)
        count = int(round(float(self.measurement_injection) * n))
        if count == 0:
            return
        z = np.asarray(z, dtype=float).reshape(-1)
        if z.shape != (self.n_dims_,) or not np.all(np.isfinite(z)):
            raise ValueError(f"measurement must be {self.n_dims_} finite numbers, got {z.tolist()}")
        std = np.broadcast_to(np.asarray(self.measurement_model.std, dtype=float), (self.n_dims_,))
        chosen = self.rng_.choice(n, count, replace=False)
        drawn = z + std * self.rng_.standard_normal((count, self.n_dims_))
        self.particles_ = self.particles_.copy()
        self.particles_[chosen] = _wrap(drawn, self._periods, self._lows)

    def _moments(self, X: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        mean = w @ X
        spread = np.sqrt(np.maximum(w @ (X - mean) ** 2, 0.0))
        for dim in np.flatnonzero(self._periods > 0):
            period, low = self._periods[dim], self._lows[dim]
            angle = 2.0 * np.pi * (X[:, dim] - low) / period
            c, s = w @ np.cos(angle), w @ np.sin(angle)
            mean[dim] = low + np.mod(np.arctan2(s, c), 2.0 * np.pi) * period / (2.0 * np.pi)
            spread[dim] = np.sqrt(-2.0 * np.log(min(max(np.hypot(c, s), 1e-300), 1.0))) * period / (2.0 * np.pi)
        return mean, spread

    def _propagate_sample(self, X, columns):
        P = self.model.mode.proba(X, self.modes_[columns])
        next_columns = _categorical(P, self.rng_.random(len(X)))
        X_next = self.model.state.sample(X, self.modes_[next_columns], self.rng_)
        return np.asarray(X_next, dtype=float), next_columns.astype(np.int64)

    def _propagate_importance(self, X, columns, parents):
        n, q, d = len(X), int(self.n_candidates), self.n_dims_
        # Uniform in the (per-dimension scaled) ball: Gaussian direction, radius ∝ u^(1/d).
        direction = self.rng_.standard_normal((n, q, d))
        direction /= np.linalg.norm(direction, axis=2, keepdims=True)
        radius = self.rng_.random((n, q, 1)) ** (1.0 / d)
        cand_x = _wrap(X[:, None, :] + self.radius_ * radius * direction, self._periods, self._lows)
        cum = self._candidate_modes[columns]  # (n, K)
        cand_k = (cum[:, None, :] < self.rng_.random((n, q, 1))).sum(axis=2).astype(np.int64)
        np.minimum(cand_k, len(self.modes_) - 1, out=cand_k)

        rows = np.arange(n)
        needed = np.zeros((n, len(self.modes_)), dtype=bool)
        needed[rows[:, None], cand_k] = True
        if self.backend == "numba":
            log_state = _log_state_term_numba(self._packed, X, cand_x, cand_k, parents)
        else:
            log_state = _log_state_term_numpy(self._packed, X, cand_x, cand_k)
        if getattr(self.model.mode, "pooling_", 0.0) > 0:  # the kernels know the unpooled rule only
            log_mode = np.full((n, len(self.modes_)), -np.inf)
            unseen = rows
        elif self.backend == "numba":
            log_mode = _log_mode_term_numba(self._packed_mode, X, columns, needed, parents)
            unseen = np.flatnonzero(~self._packed_mode.seen[columns])
        else:
            log_mode = _log_mode_term_numpy(self._packed_mode, X, columns, needed)
            unseen = np.flatnonzero(~self._packed_mode.seen[columns])
        if unseen.size:
            with np.errstate(divide="ignore"):
                log_mode[unseen] = np.log(self.model.mode.proba(X[unseen], self.modes_[columns[unseen]]))
        best = np.argmax(np.take_along_axis(log_mode, cand_k, axis=1) + log_state, axis=1)
        return cand_x[rows, best], cand_k[rows, best]

    def _propagate_rao_blackwell(self, X, alpha) -> np.ndarray:
        n, K = alpha.shape
        beta = np.zeros((n, K))
        for l in np.flatnonzero(alpha.sum(axis=0) > 0):
            beta += alpha[:, [l]] * self.model.mode.proba(X, int(self.modes_[l]))
        next_columns = _categorical(beta, self.rng_.random(n))
        X_next = np.asarray(self.model.state.sample(X, self.modes_[next_columns], self.rng_), dtype=float)
        likelihood = np.zeros((n, K))
        with_state = {int(m) for m in self.model.state.modes_}
        for k, m in enumerate(self.modes_):
            if int(m) in with_state and np.any(beta[:, k] > 0):
                likelihood[:, k] = self.model.state.density(X_next, X, int(m))
        posterior = beta * likelihood
        total = posterior.sum(axis=1, keepdims=True)
        fallback = np.eye(K)[next_columns]  # the move's own mode when every density underflowed
        self.mode_belief_ = np.where(total > 0, posterior / np.where(total > 0, total, 1.0), fallback)
        self.particles_ = X_next
        self.mode_columns_ = next_columns.astype(np.int64)
        return beta.mean(axis=0)

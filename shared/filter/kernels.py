"""Importance kernels of Algorithm 3: the model's mixtures packed in flat arrays, and the two log terms.

    from shared.filter.kernels import _PackedStateModel, _PackedModeModel, _log_state_term_numba
    packed = _PackedStateModel.from_model(model, periods)             # once per filter reset
    log_state = _log_state_term_numba(packed, X, cand_x, cand_k)      # (Np, Nq) log p(x̃ | x_i, m̃)
    packed_mode = _PackedModeModel.from_model(model, periods)                 # truncated at TRUNCATION_WIDTHS
    log_mode = _log_mode_term_numba(packed_mode, X, columns, needed)          # (Np, K) log T[l_i, k] p(x_i | l_i, k)
    table = _pair_log_densities_numba(packed_mode, pairs, X)                  # (Np, P) log p(x_i | l, k), per pair

Each has a numpy reference (``_*_numpy``) and a numba path (``_*_numba``) that give the same numbers; both drop,
per particle, the K1 components whose weight is below ``K1_RELATIVE_CUT`` of its largest, and the mode-model
kernels outside the particle's window (``TRUNCATION_WIDTHS``; ``truncation=None`` keeps every kernel). numba is
imported here only; without it the module still imports, and only the numpy backend works.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from shared.periodic import min_image

try:  # only the "numba" backend of the importance propagation needs it
    import numba

    _njit = numba.njit
except ImportError:  # numba is a dependency of mimic, but the numpy backend works without it
    numba = None

    def _njit(**_options):
        return lambda function: function  # keeps the module importable; backend="numba" is refused


BACKENDS = ("numba", "numpy")
NUMBA_AVAILABLE = numba is not None
#: per particle, K1 weights below this fraction of the largest are dropped (never changed a decision)
K1_RELATIVE_CUT = 1e-6
#: log-sum-exp terms below 1e-9 of the largest are skipped (relative error < S·1e-9): most of a mixture's
#: components are that far from any one point, and exp is the costliest operation of a step (it also avoids
#: denormal exp results, which make exp several times slower)
_EXP_FLOOR = float(np.log(1e-9))
_LOG_SQRT_2PI = 0.5 * np.log(2.0 * np.pi)
#: the mode model's kernels (one per decision pose with the hexapod preset: their number grows with the data) are
#: summed only over those within this many kernel widths of x on the window dimensions (``_window_dims``):
#: a kernel left out is below exp(-TRUNCATION_WIDTHS² / 2) ≈ 3.7e-6 of its peak, and a particle's cost depends
#: on the kernels near it, not on all of them
TRUNCATION_WIDTHS = 5.0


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
    next: np.ndarray  # (S_tot, d) centres of K2: x', or the moves (StateModel ``moves="displacement"``)
    log_weights: np.ndarray  # (S_tot,)
    inv_h_prev: np.ndarray  # (K, d)
    inv_h_next: np.ndarray  # (K, d)
    images_prev: np.ndarray  # (K, d) wrapped-kernel images per side
    images_next: np.ndarray  # (K, d)
    log_norm_next: np.ndarray  # (K,) log normalisation of K2
    periods: np.ndarray  # (d,) 0 = not periodic
    original: np.ndarray  # (S_tot,) each component's index in its mode's mixture (``StateModel.components``)
    by_original: np.ndarray  # (S_tot,) the packed components of each mode in their mixture's order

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
    def from_model(cls, model, periods: np.ndarray) -> _PackedStateModel:
        d, K = int(model.n_dims_), len(model.modes_)
        with_state = {int(m) for m in model.state.modes_}
        prev, nxt, logw, offsets = [np.zeros((0, d))], [np.zeros((0, d))], [np.zeros(0)], [0]
        original, by_original = [np.zeros(0, np.int64)], [np.zeros(0, np.int64)]
        inv_h_prev, inv_h_next, log_norm = np.ones((K, d)), np.ones((K, d)), np.zeros(K)
        for k, m in enumerate(model.modes_):
            if int(m) in with_state:
                comp = model.state.components(int(m))
                order = np.argsort(np.asarray(comp["prev"])[:, 0], kind="stable")  # for the kernels' windows
                with np.errstate(divide="ignore"):
                    logw.append(np.log(np.asarray(comp["weights"], dtype=float))[order])
                prev.append(np.asarray(comp["prev"], dtype=float)[order])
                nxt.append(np.asarray(comp["k2"], dtype=float)[order])
                inv_h_prev[k] = 1.0 / np.asarray(comp["h_prev"], dtype=float)
                inv_h_next[k] = 1.0 / np.asarray(comp["h_next"], dtype=float)
                original.append(order)
                by_original.append(offsets[-1] + np.argsort(order))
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
            np.concatenate(original).astype(np.int64),
            np.concatenate(by_original).astype(np.int64),
        )


def _reach(truncation: float | None) -> float:
    """The truncation in kernel widths, inf for none."""
    return np.inf if truncation is None else float(truncation)


def _window_dims(periods: np.ndarray) -> np.ndarray:
    """(2,) the dims the mode model's windows bound: the first two non-periodic ones (-1 where there is none).

    A periodic dim (θ) is never bounded: its kernels are summed over every image, as without truncation.
    """
    dims = np.flatnonzero(periods == 0)[:2]
    return np.concatenate([dims, np.full(2 - len(dims), -1)]).astype(np.int64)


@dataclass(frozen=True)
class _PackedModeModel:
    """The mode model's densities ``p(x | l, k)`` (paper §3.2.2) in flat arrays, per pair (l, k), with a
    sorted-grid window: on the first window dim a the components of a pair are binned in rows of
    ``truncation`` kernel widths, and sorted by row, then by their coordinate on the second window dim b. The
    components within ``truncation`` widths of x on a and b are then three contiguous runs: rows r−1, r, r+1
    of x's row r, each cut to ``x_b ± truncation`` widths by binary search. A point whose windows, over the
    pairs evaluated together, hold no component within ``truncation`` widths on every dim (θ is not bounded)
    gets the exact sums: there the nearest kernels, wherever they are, set the rule.

    ``log_transition`` holds log T[l, k]: importance only compares candidates of one particle, so the
    per-particle normaliser of p(m'|x, l) is not needed. A previous mode l never seen in the data has no T row
    (``seen[l]`` False): those particles use ``ModeModel.log_proba`` instead. ``truncation`` None: every
    component is summed.
    """

    offsets: np.ndarray  # (K*K+1,) component range of pair p = l*K + k
    centers: np.ndarray  # (S_tot, d)
    log_terms: np.ndarray  # (S_tot,) log w_s + log kernel normalisation
    rows: np.ndarray  # (S_tot,) the component's row of the window (0 everywhere without truncation)
    log_transition: np.ndarray  # (K*K,) log T[l, k]
    inv_h: np.ndarray  # (K*K, d)
    images: np.ndarray  # (K*K, d)
    seen: np.ndarray  # (K,) rows of T with data
    periods: np.ndarray  # (d,)
    window_dims: np.ndarray  # (2,) dims a and b of the window (``_window_dims``)
    reach: float  # the truncation in kernel widths; inf = none

    @functools.cached_property
    def centers_t(self) -> np.ndarray:
        return np.ascontiguousarray(self.centers.T)

    @classmethod
    def from_model(cls, model, periods: np.ndarray, truncation: float | None = TRUNCATION_WIDTHS) -> _PackedModeModel:
        modes, d = model.modes_, int(model.n_dims_)
        T = np.asarray(model.mode.transition_, dtype=float)
        K = len(modes)
        dims = _window_dims(periods)
        reach = _reach(truncation)
        centers, log_terms, rows, offsets = [np.zeros((0, d))], [np.zeros(0)], [np.zeros(0, np.int64)], [0]
        inv_h = np.ones((K * K, d))
        for l in range(K):
            for k in range(K):
                mixture = model.mode.mixtures_.get((int(modes[l]), int(modes[k]))) if T[l, k] > 0 else None
                if mixture is not None:
                    h = np.asarray(mixture.bandwidth, dtype=float)
                    inv_h[l * K + k] = 1.0 / h
                    c = np.asarray(mixture.centers, dtype=float)
                    row = _window_rows(c, dims, reach, inv_h[l * K + k])
                    order = np.lexsort((c[:, dims[1]] if dims[1] >= 0 else np.zeros(len(c)), row))
                    with np.errstate(divide="ignore"):
                        log_w = np.log(np.asarray(mixture.weights, dtype=float))
                    centers.append(c[order])
                    rows.append(row[order])
                    log_terms.append((log_w - np.sum(np.log(h)) - d * _LOG_SQRT_2PI)[order])
                offsets.append(offsets[-1] + (len(centers[-1]) if mixture is not None else 0))
        with np.errstate(divide="ignore"):
            log_transition = np.log(T).reshape(-1)
        return cls(np.array(offsets, dtype=np.int64), np.ascontiguousarray(np.concatenate(centers)),
                   np.concatenate(log_terms), np.concatenate(rows), log_transition, inv_h,
                   _image_counts(1.0 / inv_h, periods), T.sum(axis=1) > 0, np.ascontiguousarray(periods), dims,
                   reach)


def _window_rows(X: np.ndarray, dims: np.ndarray, reach: float, inv_h: np.ndarray) -> np.ndarray:
    """(n,) row of each point of X (n, d) in a window of ``reach`` widths ``1 / inv_h`` (0 without truncation)."""
    if dims[0] < 0 or not np.isfinite(reach):
        return np.zeros(len(X), dtype=np.int64)
    return np.floor(X[:, dims[0]] / (reach / inv_h[dims[0]])).astype(np.int64)


def _log_kernel(diff: np.ndarray, inv_h: np.ndarray, periods: np.ndarray, images: np.ndarray) -> np.ndarray:
    """Unnormalised log product kernel ``-½ Σ_d (δ_d / h_d)²`` of differences (..., d), with wrapped images.

    Periodic differences must come from wrapped values (|δ| < period), as every state here is.
    """
    diff = min_image(diff, periods)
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


def _window_mask(packed: _PackedModeModel, p: int, X: np.ndarray) -> np.ndarray:
    """(n, S_p) True for the components of pair p in each point's window, on the window dims only."""
    lo, hi = packed.offsets[p], packed.offsets[p + 1]
    a, b = packed.window_dims
    mask = np.ones((len(X), hi - lo), dtype=bool)
    if a < 0 or not np.isfinite(packed.reach):
        return mask
    row = _window_rows(X, packed.window_dims, packed.reach, packed.inv_h[p])
    mask &= np.abs(row[:, None] - packed.rows[None, lo:hi]) <= 1
    if b >= 0:
        reach_b = packed.reach / packed.inv_h[p, b]
        centre_b = packed.centers[None, lo:hi, b]
        mask &= (centre_b >= X[:, b, None] - reach_b) & (centre_b <= X[:, b, None] + reach_b)
    return mask


def _window_log_density(packed: _PackedModeModel, p: int, X: np.ndarray, windowed: bool = True):
    """(n,) ``log p(x | pair p)`` over each point's window (``windowed``) or over every kernel, terms below
    ``_EXP_FLOOR`` of the largest skipped; and (n,) whether the window held a kernel within the truncation
    on every dim."""
    lo, hi = packed.offsets[p], packed.offsets[p + 1]
    diff = X[:, None, :] - packed.centers[None, lo:hi, :]
    log_k = _log_kernel(diff, packed.inv_h[p], packed.periods, packed.images[p])
    inside = _window_mask(packed, p, X) if windowed else np.ones(log_k.shape, dtype=bool)
    near = np.any(inside & (log_k >= -0.5 * packed.reach ** 2), axis=1)
    arg = np.where(inside, packed.log_terms[lo:hi] + log_k, -np.inf)
    top = arg.max(axis=1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        gap = arg - top
        terms = np.where(gap > _EXP_FLOOR, np.exp(np.maximum(gap, _EXP_FLOOR)), 0.0)
        return top[:, 0] + np.log(terms.sum(axis=1)), near


def _pair_log_densities_numpy(packed: _PackedModeModel, pairs, X) -> np.ndarray:
    """(n, len(pairs)) ``log p(x | l, k)`` of ``pairs`` (columns (l, k)) over each point's windows
    (``ModeModel.log_proba``'s ``pair_log_densities``); a point whose windows hold no kernel within the
    truncation on every dim gets the exact sums: far from all of them, the nearest kernels set the rule."""
    X = np.asarray(X, dtype=float)
    K = len(packed.seen)
    out = np.empty((len(X), len(pairs)))
    todo, near = np.ones(len(X), dtype=bool), np.zeros(len(X), dtype=bool)
    for windowed in (True, False):  # then the exact sums, for the points with no kernel near them
        rows = np.flatnonzero(todo)
        for j, (l, k) in enumerate(pairs if rows.size else []):
            out[rows, j], close = _window_log_density(packed, l * K + k, X[rows], windowed)
            near[rows] |= close
        todo = ~near
    return out


def _log_mode_term_numpy(packed: _PackedModeModel, X, columns, needed) -> np.ndarray:
    """(Np, K) ``log T[l_i, k] + log p(x_i | l_i, k)`` where ``needed`` (Np, K) is True, else -inf; the
    windows of a particle are those of all pairs (l_i, ·), needed or not (``_pair_log_densities_numpy``)."""
    K = len(packed.seen)
    out = np.full(needed.shape, -np.inf)
    for l in range(K):
        rows = np.flatnonzero(columns == l)
        ks = [k for k in range(K) if packed.offsets[l * K + k + 1] > packed.offsets[l * K + k]]
        if rows.size and ks:
            out[np.ix_(rows, ks)] = (packed.log_transition[[l * K + k for k in ks]]
                                     + _pair_log_densities_numpy(packed, [(l, k) for k in ks], X[rows]))
    out[~needed] = -np.inf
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
def _nb_widest(offsets):
    width = 0
    for p in range(offsets.size - 1):
        width = max(width, offsets[p + 1] - offsets[p])
    return width


@_njit(cache=True)
def _nb_component_picks(X, uniforms, lo, hi, prev_t, log_w, original, by_original, inv_h, periods, images, reach):
    """(n,) the component (index in its mixture) drawn for each row of X among mode lo..hi's components in its
    window: within ``reach`` widths on the first coordinate (unbounded when that is periodic or reach inf), all
    of them when none in it is within reach on every dim. As ``StateModel.component_picks``: the first whose
    cumulative responsibility, in mixture order, reaches uniforms[i] of the total."""
    n = X.shape[0]
    picks = np.empty(n, np.int64)
    log_a, order, cumulative = np.empty(hi - lo), np.empty(hi - lo, np.int64), np.empty(hi - lo)
    for i in range(n):
        a, b = lo, hi
        if periods[0] == 0 and reach < np.inf:
            half = reach / inv_h[0]
            a = lo + np.searchsorted(prev_t[0, lo:hi], X[i, 0] - half)
            b = lo + np.searchsorted(prev_t[0, lo:hi], X[i, 0] + half, "right")
        _nb_log_kernels(X[i], prev_t, a, b, inv_h, periods, images, log_a)
        near = False
        for s in range(b - a):
            near = near or log_a[s] >= -0.5 * reach * reach
        if not near:
            a, b = lo, hi
            _nb_log_kernels(X[i], prev_t, a, b, inv_h, periods, images, log_a)
        m = b - a
        top = -np.inf
        for s in range(m):
            log_a[s] += log_w[a + s]
            top = max(top, log_a[s])
        if m == hi - lo:
            for s in range(m):
                order[s] = by_original[lo + s] - lo
        else:  # the window's components in mixture order (insertion sort: a window holds few)
            for s in range(m):
                key, j = s, s - 1
                while j >= 0 and original[a + order[j]] > original[a + key]:
                    order[j + 1] = order[j]
                    j -= 1
                order[j + 1] = key
        total = 0.0
        for s in range(m):
            total += np.exp(log_a[order[s]] - top)
            cumulative[s] = total
        count = 0
        for s in range(m):
            if cumulative[s] < uniforms[i] * total:
                count += 1
        picks[i] = original[a + order[min(count, m - 1)]]
    return picks


@_njit(cache=True)
def _nb_log_state_term(X, parents, cand_x, cand_k, needed, offsets, prev_t, next_t, log_w, max_log_w,
                   inv_h_prev, inv_h_next, images_prev, images_next, log_norm_next, periods, log_cut,
                   exp_floor):
    n, q, d = cand_x.shape
    n_modes = offsets.size - 1
    width = _nb_widest(offsets)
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
def _nb_window_log_density(x, lo, hi, rows, centers_t, log_terms, inv_h, periods, images, window_dims, reach,
                           exp_floor, scratch):
    """(log Σ_s exp(log_terms[s] + log K(x, c_s)) over the components lo..hi in x's window (``_PackedModeModel``;
    all of them with reach inf), terms below exp_floor of the largest skipped; whether the window held a
    kernel within reach on every dim)."""
    a, b = window_dims[0], window_dims[1]
    starts, stops = np.empty(3, np.int64), np.empty(3, np.int64)
    n_runs = 0
    if a >= 0 and reach < np.inf and hi > lo:
        row = np.int64(np.floor(x[a] / (reach / inv_h[a])))
        sorted_rows = rows[lo:hi]
        for r in range(row - 1, row + 2):
            s0, s1 = lo + np.searchsorted(sorted_rows, r), lo + np.searchsorted(sorted_rows, r, "right")
            if b >= 0 and s1 > s0:
                reach_b = reach / inv_h[b]
                keys = centers_t[b, s0:s1]
                s0, s1 = s0 + np.searchsorted(keys, x[b] - reach_b), s0 + np.searchsorted(keys, x[b] + reach_b, "right")
            if s1 > s0:
                starts[n_runs], stops[n_runs] = s0, s1
                n_runs += 1
    else:
        starts[0], stops[0], n_runs = lo, hi, 1
    m = 0
    nearest = -np.inf  # the largest unnormalised log kernel in the window
    for run in range(n_runs):
        s0, s1 = starts[run], stops[run]
        _nb_log_kernels(x, centers_t, s0, s1, inv_h, periods, images, scratch[m:])
        for s in range(s1 - s0):
            nearest = max(nearest, scratch[m + s])
            scratch[m + s] += log_terms[s0 + s]
        m += s1 - s0
    if m == 0:
        return -np.inf, False
    top = -np.inf
    for s in range(m):
        top = max(top, scratch[s])
    total = 0.0
    for s in range(m):
        gap = scratch[s] - top
        if gap == 0.0:
            total += 1.0
        elif gap > exp_floor:
            total += np.exp(gap)
    return top + np.log(total), nearest >= -0.5 * reach * reach


@_njit(cache=True)
def _nb_point_log_densities(x, pair_index, offsets, rows, centers_t, log_terms, inv_h, images, periods,
                            window_dims, reach, exp_floor, scratch, out):
    """out[j] = log p(x | pair pair_index[j]) over x's windows; the exact sums for all of them when no window
    held a kernel within reach on every dim (as ``_pair_log_densities_numpy``)."""
    near = False
    for j in range(pair_index.size):
        p = pair_index[j]
        out[j], close = _nb_window_log_density(x, offsets[p], offsets[p + 1], rows, centers_t, log_terms, inv_h[p],
                                               periods, images[p], window_dims, reach, exp_floor, scratch)
        near = near or close
    if not near:
        for j in range(pair_index.size):
            p = pair_index[j]
            out[j], _ = _nb_window_log_density(x, offsets[p], offsets[p + 1], rows, centers_t, log_terms, inv_h[p],
                                               periods, images[p], window_dims, np.inf, exp_floor, scratch)


@_njit(cache=True)
def _nb_log_mode_term(X, parents, columns, needed, offsets, rows, centers_t, log_terms, log_transition, inv_h,
                      images, periods, window_dims, reach, exp_floor):
    n, K = needed.shape
    out = np.full((n, K), -np.inf)
    scratch = np.empty(_nb_widest(offsets))
    values = np.empty(K)
    pair_index, next_modes = np.empty(K, np.int64), np.empty(K, np.int64)
    n_pairs = 0
    for i in range(n):
        if i == 0 or parents[i] != parents[i - 1]:  # copies of one resampled particle share their terms
            n_pairs = 0
            for k in range(K):
                p = columns[i] * K + k
                if offsets[p + 1] > offsets[p]:
                    pair_index[n_pairs], next_modes[n_pairs] = p, k
                    n_pairs += 1
            _nb_point_log_densities(X[i], pair_index[:n_pairs], offsets, rows, centers_t, log_terms, inv_h, images,
                                    periods, window_dims, reach, exp_floor, scratch, values)
        for j in range(n_pairs):
            if needed[i, next_modes[j]]:
                out[i, next_modes[j]] = log_transition[pair_index[j]] + values[j]
    return out


@_njit(cache=True)
def _nb_pair_log_densities(X, pair_index, offsets, rows, centers_t, log_terms, inv_h, images, periods,
                           window_dims, reach, exp_floor):
    n, d = X.shape
    out = np.empty((n, pair_index.size))
    scratch = np.empty(_nb_widest(offsets))
    for i in range(n):
        same = i > 0
        for c in range(d):
            same = same and X[i, c] == X[i - 1, c]
        if same:  # a copy of the previous row (resampled particles are adjacent)
            out[i] = out[i - 1]
        else:
            _nb_point_log_densities(X[i], pair_index, offsets, rows, centers_t, log_terms, inv_h, images, periods,
                                    window_dims, reach, exp_floor, scratch, out[i])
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
        np.ascontiguousarray(columns, dtype=np.int64), np.ascontiguousarray(needed), packed.offsets, packed.rows,
        packed.centers_t, packed.log_terms, packed.log_transition, packed.inv_h, packed.images, packed.periods,
        packed.window_dims, packed.reach, _EXP_FLOOR,
    )


def _pair_log_densities_numba(packed: _PackedModeModel, pairs, X) -> np.ndarray:
    """Numba path of ``_pair_log_densities_numpy``."""
    K = len(packed.seen)
    return _nb_pair_log_densities(
        np.ascontiguousarray(X, dtype=np.float64), np.array([l * K + k for l, k in pairs], dtype=np.int64),
        packed.offsets, packed.rows, packed.centers_t, packed.log_terms, packed.inv_h, packed.images,
        packed.periods, packed.window_dims, packed.reach, _EXP_FLOOR,
    )


def _component_picks_numba(packed: _PackedStateModel, column: int, truncation: float | None, X,
                           uniforms) -> np.ndarray:
    """``StateModel.component_picks`` for the mode in ``column`` over windows of ``truncation`` kernel widths
    (None: every component, exactly)."""
    lo, hi = packed.offsets[column], packed.offsets[column + 1]
    return _nb_component_picks(
        np.ascontiguousarray(X, dtype=np.float64), np.ascontiguousarray(uniforms, dtype=np.float64), lo, hi,
        packed.prev_t, packed.log_weights, packed.original, packed.by_original, packed.inv_h_prev[column],
        packed.periods, packed.images_prev[column], _reach(truncation),
    )

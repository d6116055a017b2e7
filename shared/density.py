"""Sparse kernel density estimation by linear programming (Virani et al. 2017, §3.2.1, Eq. 9).

    from shared.density import LPDensity
    density = LPDensity(bandwidth=0.25, nu=0.01).fit(Y)        # Y: (N, d)
    p = density.pdf(X); draws = density.sample(100, rng)

The estimate is a mixture ``f(y) = Σ_j π_j K(y, y_j)`` of product Gaussians centred on the data. The weights π
come from the LP of Eq. 9: the mixture's CDF must match the empirical CDF at every data point up to a margin σ,

    minimise  ν·σ + (1/N)·Σ_i (ξ⁺_i + ξ⁻_i)
    subject to  F_N(y_i) − K̃_i π ≤ σ + ξ⁺_i,   −F_N(y_i) + K̃_i π ≤ σ + ξ⁻_i,
                π ≥ 0, Σ π = 1, σ ≥ 0, ξ ≥ 0,

with ``K̃[i, j] = Π_d Φ((y_i^d − y_j^d) / h_d)`` and ``F_N(y_i) = #{j : y_j ≤ y_i componentwise} / N``. Most π are
zero at the optimum, so the model keeps only a few centres.

Periodic dimensions (e.g. a heading) are given as ``periodic={dim: (low, high)}``. Data are wrapped into
``[low, high)``, the kernel on that dimension is the wrapped Gaussian ``Σ_k N(y; c + kP, h²)`` (period ``P``, enough
images for the bandwidth), its CDF is the wrapped kernel's mass on ``[low, y]`` and the empirical CDF is taken in the
wrapped coordinates. So the pdf integrates to 1 over ``[low, high)`` and the LP stays consistent.

Solvers (same optimum): ``"dense"`` passes the whole LP (N×N kernel-CDF block twice) to HiGHS interior point with
crossover; ``"colgen"`` never forms that matrix: a small restricted master of some rows (points whose CDF error may
reach σ) and some π columns is re-solved with a warm-started simplex while violated rows and negatively priced
columns join and idle ones leave, until a full check of all N rows and all N columns proves optimality (see
``_generate``); ``"columns"`` is the same column generation with every row in the master from the start (no row
generation). ``"auto"`` uses dense up to 500 samples, then colgen up to ``ROW_GENERATION_MAX_DIMS`` dimensions and
columns above: in many dimensions nearly every point's CDF error reaches the margin (with ν = 1 the margin is 0
and every row with an error does), so rows join a few hundred a round until the master holds them all, each
round re-solving and re-pricing a bigger master (bench/RESULTS.md "bench.density --fit8"); the kernel-CDF rows
of every point are then computed once, as the dense LP computes its matrix.
"""

from __future__ import annotations

import functools
import time
from collections.abc import Mapping

import highspy
import numpy as np
from scipy import sparse
from scipy.special import logsumexp, ndtr

from shared.periodic import wrap_dims

#: the LP solvers ``LPDensity(solver=...)`` accepts
SOLVERS = ("auto", "dense", "colgen", "columns", "interior")
_LOG_SQRT_2PI = 0.5 * np.log(2.0 * np.pi)
#: image terms are kept while they can contribute more than about exp(-32) relative mass
_IMAGE_REACH_SIGMAS = 8.0
#: weights below this fraction of the largest one are treated as the LP's numerical zeros
_WEIGHT_THRESHOLD = 1e-9
#: matrix entries below this are dropped from the LP (HiGHS would drop them anyway, see small_matrix_value)
_SMALL_ENTRY = 1e-9
_DENSE_MAX_SAMPLES = 500
#: "auto" generates rows (colgen) up to this many dimensions of the data and starts with every row above it
ROW_GENERATION_MAX_DIMS = 6


# --------------------------------------------------------------------------------------------------- helpers


def _check_periodic(periodic, n_dims: int) -> dict[int, tuple[float, float]]:
    """Validate a ``{dim: (low, high)}`` mapping and return it with plain ints and floats."""
    if periodic is None:
        return {}
    if not isinstance(periodic, Mapping):
        raise ValueError(f"periodic must be None or a dict {{dim: (low, high)}}, got {type(periodic).__name__}")
    checked = {}
    for dim, bounds in periodic.items():
        if isinstance(dim, bool) or not isinstance(dim, (int, np.integer)) or not 0 <= int(dim) < n_dims:
            raise ValueError(f"periodic dimension {dim!r} is not an integer in [0, {n_dims})")
        try:
            low, high = (float(b) for b in bounds)
        except (TypeError, ValueError):
            raise ValueError(f"periodic[{dim}] must be a pair (low, high), got {bounds!r}") from None
        if not (np.isfinite(low) and np.isfinite(high) and low < high):
            raise ValueError(f"periodic[{dim}] needs finite low < high, got ({low}, {high})")
        checked[int(dim)] = (low, high)
    return checked


def _image_count(h: float, period: float) -> int:
    """Number K of images on each side so the wrapped Gaussian sum over k ∈ {−K..K} is accurate."""
    if not h <= period:
        raise ValueError(f"bandwidth {h:g} on a periodic dimension must not exceed its period {period:g}")
    return int(np.ceil(_IMAGE_REACH_SIGMAS * h / period)) + 1


def _log_kernel_1d(x: np.ndarray, c: np.ndarray, h: float, bounds) -> np.ndarray:
    """(n, S) log of the 1-D Gaussian (or wrapped Gaussian) kernel density at x for centres c."""
    diff = x[:, None] - c[None, :]
    if bounds is None:
        return -0.5 * (diff / h) ** 2 - np.log(h) - _LOG_SQRT_2PI
    period = bounds[1] - bounds[0]
    # nearest image first, whatever the inputs' wrapping: into the centred box [−P/2, P/2)
    diff = wrap_dims(diff[..., None], {0: (-0.5 * period, 0.5 * period)})[..., 0]
    if period >= 2.0 * _IMAGE_REACH_SIGMAS * h:
        # Narrow kernel: beyond the nearest image and the one across the cut, every image lies a period or more
        # away, over _IMAGE_REACH_SIGMAS widths further than those two: two terms are the whole sum.
        other = diff - np.where(diff >= 0.0, period, -period)
        log_sum = np.logaddexp(-0.5 * (diff / h) ** 2, -0.5 * (other / h) ** 2)
        return log_sum - np.log(h) - _LOG_SQRT_2PI
    shifts = period * np.arange(-_image_count(h, period), _image_count(h, period) + 1)
    terms = -0.5 * ((diff[..., None] - shifts) / h) ** 2
    return logsumexp(terms, axis=-1) - np.log(h) - _LOG_SQRT_2PI


def _kernel_cdf_1d(x: np.ndarray, c: np.ndarray, h: float, bounds) -> np.ndarray:
    """CDF of the 1-D (wrapped) Gaussian kernel at x for centres c, which broadcast against each other ((n, 1) and
    (1, S): the (n, S) matrix; two (P,): P pairs); for a periodic dim the mass on [low, x]."""
    if bounds is None:
        return ndtr((x - c) / h)
    low, high = bounds
    period = high - low
    x, c = (wrap_dims(v.reshape(-1, 1), {0: bounds}).reshape(v.shape) for v in (x, c))
    diff = x - c
    shifts = period * np.arange(-_image_count(h, period), _image_count(h, period) + 1)
    below = (low - c)[..., None]
    mass = ndtr((diff[..., None] - shifts) / h) - ndtr((below - shifts) / h)
    return np.clip(mass.sum(axis=-1), 0.0, 1.0)


def _as_bandwidth(h, n_dims: int) -> np.ndarray:
    h = np.broadcast_to(np.asarray(h, dtype=float), (n_dims,)).copy()
    if not np.all(np.isfinite(h) & (h > 0)):
        raise ValueError(f"bandwidth must be positive and finite in every dimension, got {h}")
    return h


def log_gaussian_kernel_matrix(X, C, h, periodic=None) -> np.ndarray:
    """(n, S) log of the product-Gaussian kernel ``K(x, c)`` with per-dimension std ``h`` (stable, no underflow)."""
    X, C = np.atleast_2d(np.asarray(X, dtype=float)), np.atleast_2d(np.asarray(C, dtype=float))
    periodic = _check_periodic(periodic, C.shape[1])
    h = _as_bandwidth(h, C.shape[1])
    log_k = np.zeros((X.shape[0], C.shape[0]))
    for dim in range(C.shape[1]):
        log_k += _log_kernel_1d(X[:, dim], C[:, dim], h[dim], periodic.get(dim))
    return log_k


def gaussian_kernel_matrix(X, C, h, periodic=None) -> np.ndarray:
    """(n, S) product-Gaussian kernel values ``K(x, c)``; periodic dims use the wrapped Gaussian."""
    return np.exp(log_gaussian_kernel_matrix(X, C, h, periodic))


def kernel_cdf_matrix(X, C, h, periodic=None, floor: float = 0.0) -> np.ndarray:
    """(n, S) kernel CDF ``K̃(x, c) = Π_d Φ_d(x^d; c^d, h_d)`` (periodic dims: wrapped mass on [low, x^d]).

    With ``floor`` > 0 the entries below it are 0 and the others exactly as without it. Every factor is at most 1,
    so an entry that falls below the floor after some dimensions stays below it: it is not computed further,
    which in many dimensions leaves most entries after the first few.
    """
    X, C = np.atleast_2d(np.asarray(X, dtype=float)), np.atleast_2d(np.asarray(C, dtype=float))
    periodic = _check_periodic(periodic, C.shape[1])
    h = _as_bandwidth(h, C.shape[1])
    if floor <= 0.0:
        cdf = np.ones((X.shape[0], C.shape[0]))
        for dim in range(C.shape[1]):
            cdf *= _kernel_cdf_1d(X[:, dim][:, None], C[:, dim][None, :], h[dim], periodic.get(dim))
        return cdf
    rows, cols = np.divmod(np.arange(X.shape[0] * C.shape[0]), C.shape[0])
    values = np.ones(rows.size)
    for dim in range(C.shape[1]):
        values *= _kernel_cdf_1d(X[rows, dim], C[cols, dim], h[dim], periodic.get(dim))
        above = values >= floor
        rows, cols, values = rows[above], cols[above], values[above]
    cdf = np.zeros((X.shape[0], C.shape[0]))
    cdf[rows, cols] = values
    return cdf


def empirical_cdf(Y: np.ndarray, block: int = 512) -> np.ndarray:
    """(N,) inclusive empirical CDF at the data points: ``#{j : y_j ≤ y_i componentwise} / N``."""
    counts = np.empty(Y.shape[0])
    for start in range(0, Y.shape[0], block):
        rows = Y[start:start + block]
        counts[start:start + block] = np.all(Y[None, :, :] <= rows[:, None, :], axis=2).sum(axis=1)
    return counts / Y.shape[0]


# --------------------------------------------------------------------------------------------------- LP solvers


def _highs(**options) -> highspy._core._Highs:
    """A silent, single-threaded HiGHS solver with ``options`` set.

    It is the C++ binding, not ``highspy.Highs``: that wrapper's ``__init__`` enables callbacks before any
    option can be set, which prints HiGHS's banner on stdout (and would corrupt ``--json`` output). The
    binding prints nothing when ``output_flag`` is switched off as its very first call.
    """
    solver = highspy._core._Highs()
    solver.setOptionValue("output_flag", False)
    solver.setOptionValue("threads", 1)
    solver.setOptionValue("small_matrix_value", _SMALL_ENTRY)
    for name, value in options.items():
        solver.setOptionValue(name, value)
    return solver


def _solve_dense(Kt: np.ndarray, target: np.ndarray, nu: float,
                 crossover: bool = True) -> tuple[np.ndarray, float, float]:
    """Solve Eq. 9 exactly as written (variables π, σ, ξ⁺, ξ⁻) with HiGHS interior point, then crossover to a
    vertex of the optimal face (the sparsest kind of optimum); ``crossover=False`` keeps the interior point's own
    optimum, inside that face where it is degenerate (many small weights, as a MOSEK interior-point solve without
    crossover returns).

    Returns (π, σ, objective).
    """
    n = Kt.shape[0]
    inf = highspy.kHighsInf
    # columns: π (N), σ, ξ⁺ (N), ξ⁻ (N);  rows: N "plus" rows, N "minus" rows, Σπ = 1
    #   plus row i :  K̃_i π + σ + ξ⁺_i ≥ F_N(y_i)      minus row i :  K̃_i π − σ − ξ⁻_i ≤ F_N(y_i)
    kt = sparse.csr_matrix(np.where(Kt >= _SMALL_ENTRY, Kt, 0.0))
    ones, eye = np.ones((n, 1)), sparse.identity(n)
    matrix = sparse.bmat([
        [kt, ones, eye, None],
        [kt, -ones, None, -eye],
        [np.ones((1, n)), None, None, None],
    ], format="csc")
    lp = highspy.HighsLp()
    lp.num_col_ = 3 * n + 1
    lp.num_row_ = 2 * n + 1
    lp.col_cost_ = np.concatenate([np.zeros(n), [nu], np.full(2 * n, 1.0 / n)])
    lp.col_lower_ = np.zeros(3 * n + 1)
    lp.col_upper_ = np.full(3 * n + 1, inf)
    lp.row_lower_ = np.concatenate([target, np.full(n, -inf), [1.0]])
    lp.row_upper_ = np.concatenate([np.full(n, inf), target, [1.0]])
    lp.a_matrix_.format_ = highspy.MatrixFormat.kColwise
    lp.a_matrix_.num_col_ = 3 * n + 1
    lp.a_matrix_.num_row_ = 2 * n + 1
    lp.a_matrix_.start_ = matrix.indptr.astype(np.int32)
    lp.a_matrix_.index_ = matrix.indices.astype(np.int32)
    lp.a_matrix_.value_ = matrix.data

    solver = _highs(solver="ipm", run_crossover="on" if crossover else "off", primal_feasibility_tolerance=1e-10,
                    dual_feasibility_tolerance=1e-10, ipm_optimality_tolerance=1e-10)
    solver.passModel(lp)
    solver.run()
    status = solver.getModelStatus()
    if status != highspy.HighsModelStatus.kOptimal:
        # IPM can stall at these tight tolerances on near-degenerate kernels (small widths): dual simplex
        # from scratch reaches the same optimum, only slower.
        solver.clearSolver()
        solver.setOptionValue("solver", "simplex")
        solver.run()
        status = solver.getModelStatus()
    if status != highspy.HighsModelStatus.kOptimal:
        raise RuntimeError(f"HiGHS did not solve the density LP: {solver.modelStatusToString(status)}")
    x = np.asarray(solver.getSolution().col_value)
    return x[:n], float(x[n]), float(solver.getInfo().objective_function_value)


_DUAL_SIMPLEX, _PRIMAL_SIMPLEX = 1, 4
_BASIC = highspy.HighsBasisStatus.kBasic
_AT_LOWER = highspy.HighsBasisStatus.kLower


def _solve_master(kt_rc, target_r, nu_n, basis, strategy):
    """Solve Eq. 9 restricted to rows R and π columns C, one ξ_i per data point, objective scaled by N.

    Because σ ≥ 0, ``ξ⁺_i + ξ⁻_i`` at the optimum equals a single ``ξ_i ≥ 0`` with
    ``|F_i − K̃_i π| ≤ σ + ξ_i``. That is written with one dense row per point and a sparse companion:
        A_i:  K̃_iC π_C + σ + ξ_i − s_i = F_i,      B_i:  s_i − 2σ − 2ξ_i ≤ 0,      s_i ≥ 0,
    so each K̃ entry appears once. Columns: σ, π_C, ξ_R, s_R; rows: Σπ = 1, A_R, B_R. Costs N·ν for σ and 1 per ξ
    keep HiGHS's absolute tolerances meaningful at any N. ``basis`` is a (col_status, row_status) warm start.
    The simplex runs unscaled: on these [0, 1] kernel-CDF entries HiGHS's scaling measured 2.5× more iterations.
    Returns (x, row duals, objective, (col_status, row_status)).
    """
    n_rows, n_cols = kt_rc.shape
    inf = highspy.kHighsInf
    ones_r, eye = np.ones((n_rows, 1)), sparse.identity(n_rows, format="csr")
    kt = sparse.csr_matrix(np.where(kt_rc >= _SMALL_ENTRY, kt_rc, 0.0))
    matrix = sparse.bmat([
        [None, np.ones((1, n_cols)), None, None],
        [ones_r, kt, eye, -eye],
        [-2.0 * ones_r, None, -2.0 * eye, eye],
    ], format="csc")
    n_var = 1 + n_cols + 2 * n_rows
    lp = highspy.HighsLp()
    lp.num_col_, lp.num_row_ = n_var, 1 + 2 * n_rows
    lp.col_cost_ = np.concatenate([[nu_n], np.zeros(n_cols), np.ones(n_rows), np.zeros(n_rows)])
    lp.col_lower_ = np.zeros(n_var)
    lp.col_upper_ = np.full(n_var, inf)
    lp.row_lower_ = np.concatenate([[1.0], target_r, np.full(n_rows, -inf)])
    lp.row_upper_ = np.concatenate([[1.0], target_r, np.zeros(n_rows)])
    lp.a_matrix_.format_ = highspy.MatrixFormat.kColwise
    lp.a_matrix_.num_col_, lp.a_matrix_.num_row_ = n_var, 1 + 2 * n_rows
    lp.a_matrix_.start_ = matrix.indptr.astype(np.int32)
    lp.a_matrix_.index_ = matrix.indices.astype(np.int32)
    lp.a_matrix_.value_ = matrix.data
    solver = _highs(solver="simplex", simplex_strategy=strategy, simplex_scale_strategy=0,
                    primal_feasibility_tolerance=1e-9, dual_feasibility_tolerance=1e-9)
    solver.passModel(lp)
    if basis is not None:
        warm = highspy.HighsBasis()
        warm.col_status, warm.row_status = basis
        warm.valid = True
        solver.setBasis(warm)
    solver.run()
    if solver.getModelStatus() != highspy.HighsModelStatus.kOptimal:
        # numerical trouble from the warm start: solve this master afresh with interior point + crossover
        solver = _highs(solver="ipm", run_crossover="on", ipm_optimality_tolerance=1e-10,
                        primal_feasibility_tolerance=1e-9, dual_feasibility_tolerance=1e-9)
        solver.passModel(lp)
        solver.run()
    status = solver.getModelStatus()
    if status != highspy.HighsModelStatus.kOptimal:
        raise RuntimeError(f"HiGHS did not solve the restricted density LP: {solver.modelStatusToString(status)}")
    solution = solver.getSolution()
    final = solver.getBasis()
    return (np.asarray(solution.col_value), np.asarray(solution.row_dual),
            float(solver.getInfo().objective_function_value), (list(final.col_status), list(final.row_status)))


#: colgen: random seed points (rows and columns), how many rows / columns may join per round, optimality tolerances
_COLGEN_SEED = 200
_COLGEN_ROWS_PER_ROUND = 300
_COLGEN_COLS_PER_ROUND = 100
_COLGEN_ROW_TOL = 1e-9
_COLGEN_PRICE_TOL = 1e-9
#: a row may leave once its CDF error stays inside (1 − ROW_SLACK)·σ, a column once its reduced cost stays above
#: COL_SLACK, for PATIENCE rounds; after PRUNE_ROUNDS rounds nothing leaves (so the loop must terminate)
_COLGEN_ROW_SLACK = 0.2
_COLGEN_COL_SLACK = 1e-3
_COLGEN_PATIENCE = 3
_COLGEN_PRUNE_ROUNDS = 500
#: joining rows / columns are at least this many bandwidths apart (Chebyshev distance), from the best SCAN candidates
_COLGEN_SPREAD_RADIUS = 1.0
_COLGEN_SPREAD_SCAN = 3000
#: kernel-CDF lines are computed about this many entries at a time (bounds the temporary memory)
_KERNEL_BLOCK_ENTRIES = 4_000_000


class _KernelLines:
    """Rows ``K̃[i, :]`` and columns ``K̃[:, j]`` of the N×N kernel-CDF matrix, each computed once when first asked.

    Column generation only ever touches the lines of points that enter the master, so this never holds the
    full matrix. The lines computed so far are kept in one 2-D store per kind (grown as needed), so a block of
    them is one fancy index rather than an array assembled line by line. Entries below ``floor`` are 0
    (``kernel_cdf_matrix``).
    """

    def __init__(self, Y, h, periodic, floor: float = 0.0):
        self.Y, self.h, self.periodic, self.floor = Y, h, periodic, floor
        n = Y.shape[0]
        self._row_slot = np.full(n, -1)
        self._col_slot = np.full(n, -1)
        self._row_store = np.empty((0, n))
        self._col_store = np.empty((0, n))

    def _fill(self, indices, as_rows: bool) -> None:
        slot = self._row_slot if as_rows else self._col_slot
        indices = np.asarray(indices, dtype=int).reshape(-1)
        missing = indices[slot[indices] < 0]
        if missing.size == 0:
            return
        store = self._row_store if as_rows else self._col_store
        used = int(slot.max()) + 1
        if used + missing.size > store.shape[0]:
            grown = np.empty((max(2 * store.shape[0], used + missing.size), self.Y.shape[0]))
            grown[:used] = store[:used]
            store = grown
            if as_rows:
                self._row_store = store
            else:
                self._col_store = store
        step = max(1, _KERNEL_BLOCK_ENTRIES // self.Y.shape[0])
        for start in range(0, missing.size, step):
            part = missing[start:start + step]
            if as_rows:
                block = kernel_cdf_matrix(self.Y[part], self.Y, self.h, self.periodic, self.floor)
            else:
                block = kernel_cdf_matrix(self.Y, self.Y[part], self.h, self.periodic, self.floor).T
            store[used:used + part.size] = block
            slot[part] = np.arange(used, used + part.size)
            used += part.size

    def rows(self, indices) -> np.ndarray:
        """(len(indices), N) block of rows."""
        self._fill(indices, as_rows=True)
        return self._row_store[self._row_slot[np.asarray(indices, dtype=int)]]

    def entries(self, row_indices, col_indices) -> np.ndarray:
        """(len(row_indices), len(col_indices)) block ``K̃[rows][:, cols]``, computing whole rows as ``rows`` does."""
        self._fill(row_indices, as_rows=True)
        return self._row_store[np.ix_(self._row_slot[np.asarray(row_indices, dtype=int)],
                                      np.asarray(col_indices, dtype=int))]

    def columns(self, indices) -> np.ndarray:
        """(N, len(indices)) block of columns."""
        self._fill(indices, as_rows=False)
        return self._col_store[self._col_slot[np.asarray(indices, dtype=int)]].T


def _solve_colgen(Y, target, h, periodic, nu, every_row: bool = False) -> tuple[np.ndarray, float, float]:
    """Solve Eq. 9 by row and column generation (``every_row``: column generation with every row in the master);
    returns (π over all N points, σ, objective)."""
    cols, pi_c, sigma, objective = _generate(Y, target, h, periodic, nu, every_row)
    pi = np.zeros(Y.shape[0])
    pi[cols] = np.maximum(pi_c, 0.0)
    return pi / pi.sum(), sigma, objective


def _generate(Y, target, h, periodic, nu, every_row: bool = False):
    """Solve Eq. 9 by row and column generation: the same optimum as the dense LP, without an N×N matrix.

    A restricted master (``_solve_master``) holds a few rows (data points whose CDF error may reach σ) and a few π
    columns, starting from a random seed. Each round checks every row against the current π (rows with
    |error| > σ join) and prices every column with the master's duals (columns with negative reduced cost join).
    Rounds with violated rows add only rows and re-solve with the dual simplex (the old basis stays dual
    feasible); otherwise they add columns and use the primal simplex (it stays primal feasible). Long-slack rows
    and long-unprofitable columns leave, so the master stays near the size of the optimal active set. The loop
    stops only when no row of the full LP is violated and no column prices out: the master's solution, with
    ξ_i = 0 and dual 0 for rows outside it and π_j = 0 for columns outside it, is then optimal for the full LP.
    With ``every_row`` the master holds every row from the start, so only columns join, and the kernel-CDF entries
    below ``_SMALL_ENTRY`` are 0 in the row check and the pricing too, as in the master (they are computed for
    every row, where leaving them out saves most of the work in many dimensions).
    Returns (master columns, π over those columns, σ, objective).
    """
    n = Y.shape[0]
    rng = np.random.default_rng(0)
    rows = cols = np.sort(rng.choice(n, min(n, _COLGEN_SEED), replace=False))
    if every_row:
        rows = np.arange(n)
    lines = _KernelLines(Y, h, periodic, floor=_SMALL_ENTRY if every_row else 0.0)

    period = np.array([periodic[d][1] - periodic[d][0] if d in periodic else np.inf for d in range(Y.shape[1])])

    def spread_out(ranked, limit):
        """Up to ``limit`` of the ranked indices, best first, skipping any within one bandwidth of a chosen one.

        Neighbouring points have nearly equal rows and columns, so one of them usually does the work of all.
        """
        chosen = []
        for index in ranked[:_COLGEN_SPREAD_SCAN]:
            if chosen:
                gap = np.abs(Y[chosen] - Y[index])
                gap = np.minimum(gap, period - gap) / h
                if np.min(np.max(gap, axis=1)) < _COLGEN_SPREAD_RADIUS:
                    continue
            chosen.append(index)
            if len(chosen) == limit:
                break
        return np.asarray(chosen, dtype=int)

    kt_rc = lines.entries(rows, cols)
    # statuses keyed by data index so the warm start survives rows and columns joining and leaving
    sigma_status = _AT_LOWER
    pi_status = dict.fromkeys(cols.tolist(), _AT_LOWER)
    pair_status = {}   # i -> (ξ_i, s_i, row A_i, row B_i) statuses
    simplex_status = _AT_LOWER
    basis, strategy = None, _DUAL_SIMPLEX
    row_age, col_age = {}, {}
    rounds = 0
    while True:
        x, duals, objective, (col_status, row_status) = _solve_master(kt_rc, target[rows], n * nu, basis, strategy)
        n_rows, n_cols = rows.size, cols.size
        sigma, pi_c = x[0], x[1:1 + n_cols]
        # full row check: CDF error of every data point under the current π
        active = pi_c > 0
        error = lines.columns(cols[active]) @ pi_c[active] - target
        violation = np.abs(error) - sigma
        in_rows = np.zeros(n, dtype=bool)
        in_rows[rows] = True
        violation[in_rows] = -np.inf
        new_rows = np.flatnonzero(violation > _COLGEN_ROW_TOL)
        new_rows = spread_out(new_rows[np.argsort(-violation[new_rows])], _COLGEN_ROWS_PER_ROUND)
        # full pricing: reduced cost of π_j is −(μ + Σ_i y_i K̃[i, j]) with y the duals of the dense rows
        mu, y = duals[0], duals[1:1 + n_rows]
        priced = y != 0
        reduced = -(y[priced] @ lines.rows(rows[priced])) - mu
        in_cols = np.zeros(n, dtype=bool)
        in_cols[cols] = True
        candidates = np.where(in_cols, np.inf, reduced)
        new_cols = np.flatnonzero(candidates < -_COLGEN_PRICE_TOL)
        new_cols = spread_out(new_cols[np.argsort(candidates[new_cols])], _COLGEN_COLS_PER_ROUND)
        if new_rows.size == 0 and new_cols.size == 0:
            break
        # violated rows keep the basis dual feasible (dual simplex); with none, new columns keep it primal feasible
        if new_rows.size:
            new_cols, strategy = new_cols[:0], _DUAL_SIMPLEX
        else:
            strategy = _PRIMAL_SIMPLEX
        # remember the basis by data index
        sigma_status = col_status[0]
        simplex_status = row_status[0]
        pi_status = {int(j): col_status[1 + k] for k, j in enumerate(cols)}
        pair_status = {int(i): (col_status[1 + n_cols + k], col_status[1 + n_cols + n_rows + k],
                                row_status[1 + k], row_status[1 + n_rows + k]) for k, i in enumerate(rows)}
        # leave: rows well inside the margin whose s_i and B_i logical are basic (the basis stays valid without
        # them) and nonbasic columns that price as clearly unprofitable, each after _COLGEN_PATIENCE such rounds.
        # After _COLGEN_PRUNE_ROUNDS nothing leaves any more, so plain row/column generation must terminate.
        rounds += 1
        pruning = rounds < _COLGEN_PRUNE_ROUNDS
        slack = pruning & (np.abs(error[rows]) < (1.0 - _COLGEN_ROW_SLACK) * sigma)
        slack &= np.array([pair_status[int(i)][1] == _BASIC and pair_status[int(i)][3] == _BASIC for i in rows])
        row_age = {int(i): row_age.get(int(i), 0) + 1 if s else 0 for i, s in zip(rows, slack)}
        idle = pruning & (reduced[cols] > _COLGEN_COL_SLACK) & np.array([pi_status[int(j)] != _BASIC for j in cols])
        col_age = {int(j): col_age.get(int(j), 0) + 1 if s else 0 for j, s in zip(cols, idle)}
        keep_rows = np.array([row_age[int(i)] < _COLGEN_PATIENCE for i in rows])
        keep_cols = np.array([col_age[int(j)] < _COLGEN_PATIENCE for j in cols])
        rows_next = np.concatenate([rows[keep_rows], new_rows])
        cols_next = np.concatenate([cols[keep_cols], new_cols])
        kt_rc = lines.entries(rows_next, cols_next)
        rows, cols = rows_next, cols_next
        # new columns at their lower bound; a new row pair brings two basic variables (s_i and B_i's logical)
        new_pair = (_AT_LOWER, _BASIC, _AT_LOWER, _BASIC)
        pairs = [pair_status.get(int(i), new_pair) for i in rows]
        col_status = ([sigma_status] + [pi_status.get(int(j), _AT_LOWER) for j in cols]
                      + [p[0] for p in pairs] + [p[1] for p in pairs])
        row_status = [simplex_status] + [p[2] for p in pairs] + [p[3] for p in pairs]
        basis = (col_status, row_status)
    return cols, pi_c, float(sigma), objective / n


# --------------------------------------------------------------------------------------------------- estimator


def auto_solver(n_samples: int, n_dims: int) -> str:
    """The solver ``"auto"`` uses for ``n_samples`` points in ``n_dims`` dimensions (module docstring)."""
    if n_samples <= _DENSE_MAX_SAMPLES:
        return "dense"
    return "colgen" if n_dims <= ROW_GENERATION_MAX_DIMS else "columns"


class LPDensity:
    """Sparse Gaussian-mixture density fitted by the CDF-matching LP of Eq. 9.

    bandwidth: kernel std per dimension — a scalar, an array (d,), or ``"cv"`` (chosen by k-fold held-out
    log-likelihood over a grid of multiples of Scott's rule). nu ∈ (0, 1] weighs the margin σ. solver:
    ``"dense"`` (full LP, HiGHS IPM with crossover), ``"colgen"`` (column and row generation, same optimum, for
    large N), ``"columns"`` (column generation over every row, same optimum, for many dimensions), ``"auto"``
    (dense up to 500 samples, then colgen up to ``ROW_GENERATION_MAX_DIMS`` dimensions, columns above) or
    ``"interior"`` (the full LP's interior-point optimum without crossover: the same objective, but where the
    optimum is degenerate a mixture of many more components). periodic: ``{dim: (low, high)}`` for circular
    dimensions.
    """

    def __init__(self, bandwidth=0.1, nu=0.01, solver="auto", periodic=None):
        self.bandwidth = bandwidth
        self.nu = nu
        self.solver = solver
        self.periodic = periodic

    def get_params(self, deep=True) -> dict:
        return {"bandwidth": self.bandwidth, "nu": self.nu, "solver": self.solver, "periodic": self.periodic}

    def set_params(self, **params) -> "LPDensity":
        for name, value in params.items():
            if name not in self.get_params():
                raise ValueError(f"unknown parameter {name!r}; expected one of {sorted(self.get_params())}")
            setattr(self, name, value)
        return self

    # ------------------------------------------------------------------------------------------- fitting

    def _validated(self, X) -> tuple[np.ndarray, dict, float, str]:
        try:
            Y = np.asarray(X, dtype=float)
        except (TypeError, ValueError):
            raise ValueError("X must be a numeric array of shape (N, d)") from None
        if Y.ndim != 2:
            raise ValueError(f"X must be 2-D (N samples, d dims), got shape {Y.shape}; "
                             "use X.reshape(-1, 1) for 1-D data")
        if Y.shape[0] < 2 or Y.shape[1] < 1:
            raise ValueError(f"need at least 2 samples and 1 dimension, got shape {Y.shape}")
        if not np.all(np.isfinite(Y)):
            raise ValueError("X contains NaN or infinite values")
        nu = self.nu
        if isinstance(nu, bool) or not isinstance(nu, (int, float, np.number)) or not 0 < float(nu) <= 1:
            raise ValueError(f"nu must be a number in (0, 1], got {nu!r}")
        if self.solver not in SOLVERS:
            raise ValueError(f"solver must be one of {SOLVERS}, got {self.solver!r}")
        periodic = _check_periodic(self.periodic, Y.shape[1])
        return wrap_dims(Y, periodic), periodic, float(nu), self.solver

    def _checked_bandwidth(self, n_dims: int) -> np.ndarray:
        h = np.asarray(self.bandwidth, dtype=float)
        if h.ndim > 1 or (h.ndim == 1 and h.shape[0] != n_dims):
            raise ValueError(f"bandwidth must be a scalar, an array of shape ({n_dims},) or 'cv', got shape {h.shape}")
        return _as_bandwidth(h, n_dims)

    def fit(self, X) -> "LPDensity":
        """Solve the LP of Eq. 9 on the rows of X (N, d) and keep the centres with non-zero weight."""
        Y, periodic, nu, solver = self._validated(X)
        started = time.perf_counter()
        if isinstance(self.bandwidth, str):
            if self.bandwidth != "cv":
                raise ValueError(f"bandwidth must be a positive scalar, an array or 'cv', got {self.bandwidth!r}")
            cv_bandwidths, cv_scores = _cross_validate(Y, periodic, functools.partial(_lp_logpdf, nu=nu))
            h = cv_bandwidths[int(np.argmax(cv_scores))]
        else:
            h = self._checked_bandwidth(Y.shape[1])
        if solver == "auto":
            solver = auto_solver(*Y.shape)
        pi, sigma, objective = _fit_lp(Y, h, periodic, nu, solver)
        if isinstance(self.bandwidth, str):
            self.cv_bandwidths_, self.cv_scores_ = cv_bandwidths, cv_scores
        keep = pi > _WEIGHT_THRESHOLD * pi.max()
        self.centers_ = Y[keep]
        self.weights_ = pi[keep] / pi[keep].sum()
        self.bandwidth_ = h
        self.periodic_ = periodic
        self.sigma_ = sigma
        self.objective_ = objective
        self.n_samples_ = Y.shape[0]
        self.n_features_in_ = Y.shape[1]
        self.solver_ = solver
        self.fit_seconds_ = time.perf_counter() - started
        return self

    # ------------------------------------------------------------------------------------------- evaluation

    def _check_fitted_input(self, X) -> np.ndarray:
        if not hasattr(self, "weights_"):
            raise ValueError("this LPDensity is not fitted yet; call fit(X) first")
        X = np.asarray(X, dtype=float)
        if X.ndim != 2 or X.shape[1] != self.centers_.shape[1]:
            raise ValueError(f"X must have shape (n, {self.centers_.shape[1]}), got {X.shape}")
        return wrap_dims(X, self.periodic_)

    def logpdf(self, X) -> np.ndarray:
        """(n,) log density at the rows of X (stable in the far tails)."""
        X = self._check_fitted_input(X)
        log_k = log_gaussian_kernel_matrix(X, self.centers_, self.bandwidth_, self.periodic_)
        return logsumexp(log_k + np.log(self.weights_), axis=1)

    def pdf(self, X) -> np.ndarray:
        """(n,) density at the rows of X."""
        return np.exp(self.logpdf(X))

    def cdf(self, X) -> np.ndarray:
        """(n,) mixture CDF ``P(Y ≤ x componentwise)``; on a periodic dim the mass on ``[low, x]``."""
        X = self._check_fitted_input(X)
        return kernel_cdf_matrix(X, self.centers_, self.bandwidth_, self.periodic_) @ self.weights_

    def marginal(self, dims) -> "LPDensity":
        """The fitted density of the dimensions ``dims`` (same weights, centres and bandwidths restricted).

        sigma_ and objective_ are those of the joint fit.
        """
        if not hasattr(self, "weights_"):
            raise ValueError("this LPDensity is not fitted yet; call fit(X) first")
        dims = np.atleast_1d(np.asarray(dims))
        n_dims = self.centers_.shape[1]
        valid = dims.ndim == 1 and dims.size > 0 and np.issubdtype(dims.dtype, np.integer)
        if not valid or np.any((dims < 0) | (dims >= n_dims)) or len(set(dims.tolist())) != dims.size:
            raise ValueError(f"dims must be distinct integers in [0, {n_dims}), got {dims.tolist()}")
        periodic = {new: self.periodic_[old] for new, old in enumerate(dims.tolist()) if old in self.periodic_}
        bandwidth = self.bandwidth_[dims]
        marginal = LPDensity(bandwidth=bandwidth.copy(), nu=self.nu, solver=self.solver, periodic=periodic or None)
        marginal.centers_ = self.centers_[:, dims].copy()
        marginal.weights_ = self.weights_.copy()
        marginal.bandwidth_ = bandwidth.copy()
        marginal.periodic_ = periodic
        for name in ("sigma_", "objective_", "n_samples_", "solver_", "fit_seconds_"):
            setattr(marginal, name, getattr(self, name))
        marginal.n_features_in_ = dims.size
        return marginal

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """(n, d) independent draws: pick a centre by weight, add Gaussian noise, wrap periodic dims."""
        if not hasattr(self, "weights_"):
            raise ValueError("this LPDensity is not fitted yet; call fit(X) first")
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 0:
            raise ValueError(f"n must be a non-negative integer, got {n!r}")
        if not isinstance(rng, np.random.Generator):
            raise ValueError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        chosen = rng.choice(self.weights_.size, size=int(n), p=self.weights_)
        draws = self.centers_[chosen] + rng.standard_normal((int(n), self.centers_.shape[1])) * self.bandwidth_
        return wrap_dims(draws, self.periodic_)


def _spread(Y: np.ndarray, periodic: dict) -> np.ndarray:
    """(d,) robust scale per dimension: min(std, IQR/1.349); circular std on periodic dims."""
    spread = np.minimum(Y.std(axis=0), np.subtract(*np.percentile(Y, [75, 25], axis=0)) / 1.349)
    for dim, (low, high) in periodic.items():
        angle = 2.0 * np.pi * (Y[:, dim] - low) / (high - low)
        resultant = np.clip(np.hypot(np.cos(angle).mean(), np.sin(angle).mean()), 1e-12, 1.0)
        spread[dim] = np.sqrt(-2.0 * np.log(resultant)) * (high - low) / (2.0 * np.pi)
    return spread


def scott_bandwidth(Y: np.ndarray, periodic=None) -> np.ndarray:
    """(d,) Scott's rule ``spread_d · N^(−1/(d+4))`` (robust spread; circular spread on periodic dims)."""
    Y = np.atleast_2d(np.asarray(Y, dtype=float))
    spread = _spread(Y, _check_periodic(periodic, Y.shape[1]))
    if not np.all(spread > 0):
        flat = np.flatnonzero(~(spread > 0)).tolist()
        raise ValueError(f"cannot choose a bandwidth: dimensions {flat} have no spread")
    return spread * Y.shape[0] ** (-1.0 / (Y.shape[1] + 4))


def _within_periods(h: np.ndarray, periodic: dict) -> np.ndarray:
    """Bandwidths with periodic dims capped at their period (a wider wrapped kernel is flat anyway)."""
    h = np.array(h, dtype=float)
    for dim, (low, high) in periodic.items():
        h[..., dim] = np.minimum(h[..., dim], high - low)
    return h


#: cross-validation grid: multiples of Scott's rule, folds, and the largest training subsample per fold
CV_MULTIPLIERS = np.geomspace(0.25, 4.0, 9)
CV_FOLDS = 3
CV_MAX_TRAIN = 400


def _lp_logpdf(train: np.ndarray, query: np.ndarray, bandwidth: np.ndarray, periodic: dict, nu: float) -> np.ndarray:
    """Log density at ``query`` of the Eq. 9 fit on ``train``."""
    return LPDensity(bandwidth=bandwidth, nu=nu, solver="auto", periodic=periodic or None).fit(train).logpdf(query)


def _parzen_logpdf(train: np.ndarray, query: np.ndarray, bandwidth: np.ndarray, periodic: dict) -> np.ndarray:
    """Log density at ``query`` of the equal-weight mixture with a kernel on every row of ``train``."""
    return logsumexp(log_gaussian_kernel_matrix(query, train, bandwidth, periodic), axis=1) - np.log(len(train))


def _cross_validate(Y: np.ndarray, periodic: dict, fold_logpdf) -> tuple[np.ndarray, np.ndarray]:
    """k-fold held-out mean log-likelihood for each multiple of Scott's rule; ``fold_logpdf(train, query,
    bandwidth, periodic)`` is the estimator's log density at ``query`` when fitted on ``train``.

    Fold fits use at most CV_MAX_TRAIN training points (so they stay cheap); a multiple chosen at the fold
    size is applied to Scott's rule at the full N, so the returned (grid, d) bandwidths are for fitting on all of Y.
    """
    rng = np.random.default_rng(0)  # fixed folds: the same data always gives the same choice
    n = Y.shape[0]
    if n < 2 * CV_FOLDS:
        raise ValueError(f"bandwidth='cv' needs at least {2 * CV_FOLDS} samples, got {n}")
    folds = np.array_split(rng.permutation(n), CV_FOLDS)
    scores = np.zeros(len(CV_MULTIPLIERS))
    for k, held_out in enumerate(folds):
        train = np.concatenate([f for j, f in enumerate(folds) if j != k])
        if train.size > CV_MAX_TRAIN:
            train = rng.choice(train, CV_MAX_TRAIN, replace=False)
        base = scott_bandwidth(Y[train], periodic)
        for g, multiplier in enumerate(CV_MULTIPLIERS):
            bandwidth = _within_periods(multiplier * base, periodic)
            scores[g] += fold_logpdf(Y[train], Y[held_out], bandwidth, periodic).mean() / CV_FOLDS
    return _within_periods(CV_MULTIPLIERS[:, None] * scott_bandwidth(Y, periodic)[None, :], periodic), scores


def cv_kernel_bandwidth(Y, periodic=None) -> np.ndarray:
    """Width of an equal-weight kernel mixture on Y (N, d) with the best held-out log-likelihood on the same
    grid and folds as ``LPDensity(bandwidth="cv")``."""
    Y = np.atleast_2d(np.asarray(Y, dtype=float))
    periodic = _check_periodic(periodic, Y.shape[1])
    Y = wrap_dims(Y, periodic)
    bandwidths, scores = _cross_validate(Y, periodic, _parzen_logpdf)
    return bandwidths[int(np.argmax(scores))]


def _fit_lp(Y, h, periodic, nu, solver):
    target = empirical_cdf(Y)
    if solver in ("colgen", "columns"):
        return _solve_colgen(Y, target, h, periodic, nu, every_row=solver == "columns")
    return _solve_dense(kernel_cdf_matrix(Y, Y, h, periodic), target, nu, crossover=solver != "interior")

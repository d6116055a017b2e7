"""Speed of one particle-filter step with Algorithm 3 ("importance") against the literal per-particle loops.

    python -m bench.filter [--json] [--steps 15] [--literal-steps 2]

Set-up: a synthetic hexapod-like HybridModel (3-D state x, y, yaw with periodic yaw; 7 modes; every state
density and every mode density has 250 components), assembled from the real model classes. Case: N_p = 1000,
N_q = 32. The literal version is Algorithm 3 written plainly: loops over particles and candidates, numpy only
over the mixture components, and an argmax. It gets the very same candidates as the vectorised kernels, so
their choices are compared too (its timing leaves out drawing the candidates, which only flatters it). Also
reported: N_p ∈ {100, 1000, 10000}, the numpy backend, and where the time of a step goes. With --json the last
line is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from shared.filter import (
    ALGORITHM_1,
    GaussianMeasurement,
    ParticleFilter,
    _log_mode_term_numba,
    _log_mode_term_numpy,
    _log_state_term_numba,
    _log_state_term_numpy,
    low_variance_resample,
)
from shared.models import HybridModel, KernelMixture, ModeModel, StateModel

N_MODES, N_COMPONENTS, ARENA = 7, 250, 4.0
#: (forward step m, turn rad) per mode: straight, right, left at two heights, and turning on the spot
MOVES = [(0.10, 0.0), (0.05, -0.3), (0.05, 0.3), (0.06, 0.0), (0.03, 0.3), (0.03, -0.3), (0.0, 0.5)]
YAW = (-np.pi, np.pi)


def _wrap_yaw(a):
    return np.mod(a + np.pi, 2 * np.pi) - np.pi


def _poses(rng, n):
    return np.column_stack([rng.uniform(0, ARENA, (n, 2)), rng.uniform(*YAW, n)])


def synthetic_model(rng: np.random.Generator) -> HybridModel:
    """7-mode, 3-D model with 250 components per density, assembled the way ``HybridModel.from_bytes`` does."""
    periodic = {2: YAW}
    state, pairs = {}, {}
    for m, (forward, turn) in enumerate(MOVES, start=1):
        prev = _poses(rng, N_COMPONENTS)
        nxt = prev + np.column_stack([forward * np.cos(prev[:, 2]), forward * np.sin(prev[:, 2]),
                                      np.full(N_COMPONENTS, turn)])
        nxt += rng.normal(0, [0.005, 0.005, 0.01], nxt.shape)
        nxt[:, 2] = _wrap_yaw(nxt[:, 2])
        h = np.array([0.02, 0.02, 0.04, 0.1, 0.1, 0.15])
        state[m] = KernelMixture(np.hstack([nxt, prev]), rng.dirichlet(np.ones(N_COMPONENTS)), h, {2: YAW, 5: YAW})
        for l in range(1, N_MODES + 1):
            pairs[(l, m)] = KernelMixture(_poses(rng, N_COMPONENTS), rng.dirichlet(np.ones(N_COMPONENTS)),
                                          np.array([0.15, 0.15, 0.3]), periodic)
    counts = np.full((N_MODES, N_MODES), 3.0) + 100.0 * np.eye(N_MODES)
    return HybridModel.from_parts(state=StateModel(state, 3, periodic),
                                  mode=ModeModel(np.arange(1, N_MODES + 1), counts, pairs, 3), periodic=periodic)


def _plain_log_kernel(diff, h):
    """log of the product Gaussian kernel for differences (S, d) with std h (d,), yaw on its nearest image."""
    diff = diff.copy()
    diff[:, 2] = _wrap_yaw(diff[:, 2])
    return -0.5 * np.sum((diff / h) ** 2, axis=1) - np.sum(np.log(h)) - 1.5 * np.log(2 * np.pi)


def literal_choices(model, X, columns, cand_x, cand_k) -> np.ndarray:
    """Algorithm 3 as written, one particle and one candidate at a time, numpy only over the S components.

    For particle i: p(m̃|x, m) = T[m, m̃] p(x|m, m̃) / Σ_k T[m, k] p(x|m, k); for each candidate
    p(x̃|x, m̃) = Σ_s w_s K2(x̃, z'_s) K1(x, z_s) / Σ_s w_s K1(x, z_s); keep the argmax of their product.
    """
    modes, T = model.modes_, model.mode.transition_
    state = {int(m): model.state.components(int(m)) for m in modes}
    chosen = np.empty(len(X), dtype=int)
    for i in range(len(X)):
        l = columns[i]
        mode_density = np.zeros(len(modes))
        for k, m in enumerate(modes):
            mix = model.mode.mixtures_[(int(modes[l]), int(m))]
            mode_density[k] = T[l, k] * np.sum(mix.weights * np.exp(_plain_log_kernel(X[i] - mix.centers,
                                                                                        mix.bandwidth)))
        mode_proba = mode_density / mode_density.sum()
        best, best_q = -np.inf, 0
        for q in range(cand_x.shape[1]):
            comp = state[int(modes[cand_k[i, q]])]
            k1 = comp["weights"] * np.exp(_plain_log_kernel(X[i] - comp["prev"], comp["h_prev"]))
            k2 = np.exp(_plain_log_kernel(cand_x[i, q] - comp["next"], comp["h_next"]))
            importance = mode_proba[cand_k[i, q]] * np.sum(k1 * k2) / np.sum(k1)
            if importance > best:
                best, best_q = importance, q
        chosen[i] = best_q
    return chosen


def _trajectory(n_steps: int, rng) -> np.ndarray:
    """Poses of a robot walking straight (mode 1) from the arena's centre, as measured (std 0.02 m, 0.05 rad)."""
    pose, poses = np.array([2.0, 2.0, 0.3]), []
    for _ in range(n_steps):
        poses.append(pose + rng.normal(0, [0.02, 0.02, 0.05]))
        pose = pose + [0.1 * np.cos(pose[2]), 0.1 * np.sin(pose[2]), 0.0]
    return np.array(poses)


def _filter(model, n_particles, backend="numba", seed=0) -> ParticleFilter:
    meas = GaussianMeasurement(std=[0.02, 0.02, 0.05], outlier_weight=0.0, periodic={2: YAW})
    return ParticleFilter(model, meas, ALGORITHM_1.replace(n_particles=n_particles, n_candidates=32, propagation="importance", backend=backend), rng=seed)


def step_times(model, n_particles, n_steps, backend="numba") -> tuple[np.ndarray, np.ndarray]:
    """Wall and CPU (this process) milliseconds of each timed step; CPU time is less hurt by a loaded machine."""
    zs = _trajectory(n_steps + 3, np.random.default_rng(1))
    pf = _filter(model, n_particles, backend).reset(zs[0], 1)
    for z in zs[:3]:  # warm-up: numba compilation/cache load, first allocations
        pf.step(z)
    wall, cpu = [], []
    for z in zs[3:]:
        start, start_cpu = time.perf_counter(), time.process_time()
        pf.step(z)
        wall.append(time.perf_counter() - start)
        cpu.append(time.process_time() - start_cpu)
    return 1000.0 * np.array(wall), 1000.0 * np.array(cpu)


def _timed(fn, repeats=7):
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - start)
    return result, 1000.0 * float(np.median(times))


def breakdown(model, n_particles=1000):
    """Median ms of each stage of one importance step, on the particles of a running filter (the kernels here
    see every row as its own particle; in a step, copies of one resampled particle share their K1 and mode
    terms)."""
    zs = _trajectory(6, np.random.default_rng(1))
    pf = _filter(model, n_particles).reset(zs[0], 1)
    for z in zs[:5]:
        pf.step(z)
    X, columns, rng = pf.particles_, pf.mode_columns_, np.random.default_rng(0)
    proposal = pf.proposal_
    n, q, d, modes = len(X), 32, 3, model.modes_
    stages = {}
    _, stages["measurement"] = _timed(lambda: pf.measurement_model.logpdf(zs[5], X))
    _, stages["resampling"] = _timed(lambda: low_variance_resample(np.full(n, 1.0 / n), rng))

    def draws():
        return rng.standard_normal((n, q, d)), rng.random((n, q, 1)), proposal.draw_modes(columns)

    _, stages["candidate draws"] = _timed(draws)
    cand_x = X[:, None, :] + proposal.radius * rng.uniform(-0.5, 0.5, (n, q, d))
    cand_x[..., 2] = _wrap_yaw(cand_x[..., 2])
    cand_k = proposal.draw_modes(columns)
    needed = np.zeros((n, len(modes)), dtype=bool)
    needed[np.arange(n)[:, None], cand_k] = True
    _, stages["mode term, numba"] = _timed(lambda: _log_mode_term_numba(proposal.packed_mode, X, columns, needed))
    _, stages["mode term, numpy"] = _timed(lambda: _log_mode_term_numpy(proposal.packed_mode, X, columns, needed), 3)
    _, stages["state term, numba"] = _timed(lambda: _log_state_term_numba(proposal.packed_state, X, cand_x, cand_k))
    _, stages["state term, numpy"] = _timed(lambda: _log_state_term_numpy(proposal.packed_state, X, cand_x, cand_k), 3)
    _, stages["ModeModel.proba (not used)"] = _timed(lambda: model.mode.proba(X, modes[columns]), 3)
    return pf, X, columns, cand_x, cand_k, stages


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=15, help="timed filter steps per case")
    parser.add_argument("--literal-steps", type=int, default=2, help="timed steps of the literal algorithm")
    parser.add_argument("--json", action="store_true", help="end with one JSON line of the figures")
    args = parser.parse_args(argv)

    model = synthetic_model(np.random.default_rng(0))
    print(f"synthetic model: 3-D (yaw periodic), {N_MODES} modes, {N_COMPONENTS} components per density; "
          "propagation=importance, N_q=32")
    medians, cpu_medians = {}, {}
    for n_particles in (100, 1000, 10000):
        times, cpu = step_times(model, n_particles, args.steps if n_particles < 10000 else max(3, args.steps // 3))
        medians[n_particles], cpu_medians[n_particles] = float(np.median(times)), float(np.median(cpu))
        print(f"  N_p={n_particles:>5}: filter step median {medians[n_particles]:8.2f} ms wall, "
              f"{cpu_medians[n_particles]:8.2f} ms CPU (wall min {times.min():.2f}, max {times.max():.2f}, "
              f"{len(times)} steps)")
    numpy_times, _ = step_times(model, 1000, max(3, args.steps // 3), backend="numpy")
    numpy_ms = float(np.median(numpy_times))
    print(f"  N_p= 1000, numpy backend: filter step median {numpy_ms:8.2f} ms wall")

    pf, X, columns, cand_x, cand_k, stages = breakdown(model)
    print("  where a N_p=1000 step goes (median ms):")
    for name, ms in stages.items():
        print(f"    {name:<30} {ms:8.2f}")

    needed = np.zeros((len(X), len(model.modes_)), dtype=bool)
    needed[np.arange(len(X))[:, None], cand_k] = True
    fast_choice = np.argmax(
        np.take_along_axis(_log_mode_term_numba(pf.proposal_.packed_mode, X, columns, needed), cand_k, axis=1)
        + _log_state_term_numba(pf.proposal_.packed_state, X, cand_x, cand_k), axis=1)
    literal_ms = []
    for _ in range(args.literal_steps):
        start = time.perf_counter()
        literal = literal_choices(model, X, columns, cand_x, cand_k)
        literal_ms.append(1000.0 * (time.perf_counter() - start))
    literal_median = float(np.median(literal_ms))
    agree = float(np.mean(literal == fast_choice))
    speedup = literal_median / medians[1000]
    print(f"  literal Algorithm 3 (per-particle, per-candidate loops), N_p=1000: {literal_median:.0f} ms per step "
          f"({args.literal_steps} steps); same candidate chosen for {100 * agree:.1f} % of the particles")
    print(f"  speed-up of the filter step over the literal loops: {speedup:.0f}x "
          f"(targets: <= 10 ms median, >= 50x)")
    if args.json:
        print(json.dumps({
            "step_ms_median": medians[1000],
            "speedup_vs_literal": speedup,
            "literal_ms_median": literal_median,
            "step_ms_median_by_particles": {str(k): v for k, v in medians.items()},
            "step_cpu_ms_median_by_particles": {str(k): v for k, v in cpu_medians.items()},
            "numpy_backend_step_ms_median": numpy_ms,
            "stages_ms": stages,
            "literal_same_choice_fraction": agree,
        }))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

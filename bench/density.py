"""Speed of the Eq. 9 density LP: column/row generation against the full dense LP, and density evaluation.

    python -m bench.density [--sizes 250,500,1000,2000,5000,10000] [--dims 3,6] [--quick] [--no-compare] [--no-pose]
    python -m bench.density --fit8 [--demos 30] [--width 0.1] [--baseline dbd993c]      # part 3 only (mimic[gym])

Part 1 — fitting. Data: a seeded three-component Gaussian mixture (component std 0.5) in d dimensions;
ν = 0.01, h = 0.25 for d = 3 and h = 0.5 for d = 6 (about Scott's rule for this data at N ≈ 2000). Each solve
runs in a fresh subprocess, so peak RSS is per case. The baseline is ``solver="dense"`` (the LP exactly as
written, HiGHS interior point + crossover), skipped above N = 2000 where it would take more than 3 minutes.
Targets (2-core machine): N = 2000 colgen ≥ 8× faster than dense with the same objective (1e-6 relative);
N = 10000 in ≤ 90 s and ≤ 4 GB peak RSS. A second table ("d = 0") fits moves (x', x) of a planar walker with small
bandwidths and periodic headings, where about half the points keep weight: the regime where colgen is weakest.

Part 2 — evaluation. ``StateModel.density`` of a fitted ``HybridModel`` against statsmodels'
``KDEMultivariateConditional`` (the full kernel conditional density over every training pair, same
bandwidths) on the same queries.

Part 3 — the hybrid model at 8 dimensions (``--fit8``). ``HybridModel.fit`` on the first ``--demos`` successful
episodes of LunarLander-v3's expert (services/plant/experts, seeds from 0; 8-dimensional observation, 4 actions)
with the hexapod preset's settings (ν = 1, kernel mode densities, pooled mode rule, displacement moves), no
periodic dimension, no initial mode, and widths ``--width`` × each observation dimension's std over the
demonstrations. It runs twice in fresh subprocesses: on today's ``shared/`` and on the ``shared/`` of commit
``--baseline`` (default dbd993c, main before the 8-dimension work), extracted with ``git archive``. Printed: each
fit's seconds, and per density its samples, components and LP objective in both runs. Target: 30 demonstrations
in ≤ 60 s.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
import warnings

import numpy as np

BANDWIDTH = {3: 0.25, 6: 0.5}
NU = 0.01
DENSE_MAX_N = 2000
POSE_SIZES = [300, 1000]


def mixture(n: int, d: int, seed: int = 0) -> np.ndarray:
    """Seeded three-component Gaussian mixture in d dimensions (component std 0.5)."""
    rng = np.random.default_rng(seed)
    means = np.array([[-1.0] * d, [1.0] * d, [0.0] + [2.0] * (d - 1)])
    return means[rng.integers(0, 3, n)] + 0.5 * rng.standard_normal((n, d))


def pose_pairs(n: int, seed: int = 2) -> np.ndarray:
    """(n, 6) moves (x', x) of a planar walker (x, y, heading) stepping 0.1 forward and turning 0.1 rad."""
    rng = np.random.default_rng(seed)
    prev = np.column_stack([rng.uniform(0, 4, (n, 2)), rng.uniform(-np.pi, np.pi, n)])
    step = np.column_stack([0.1 * np.cos(prev[:, 2]), 0.1 * np.sin(prev[:, 2]), np.full(n, 0.1)])
    nxt = prev + step + rng.normal(0, [0.005, 0.005, 0.01], (n, 3))
    nxt[:, 2] = np.mod(nxt[:, 2] + np.pi, 2 * np.pi) - np.pi
    return np.column_stack([nxt, prev])


POSE_BANDWIDTH = np.array([0.02, 0.02, 0.04, 0.1, 0.1, 0.15])
POSE_PERIODIC = {2: (-np.pi, np.pi), 5: (-np.pi, np.pi)}


def solve_once(solver: str, n: int, d: int) -> dict:
    """Fit one case in this process and report time, objective, components and this process's peak RSS.

    d = 0 selects the pose-pair data (6-D, periodic headings) instead of the mixture.
    """
    from shared.density import LPDensity

    if d == 0:
        Y, model = pose_pairs(n), LPDensity(bandwidth=POSE_BANDWIDTH, nu=NU, solver=solver, periodic=POSE_PERIODIC)
    else:
        Y, model = mixture(n, d), LPDensity(bandwidth=BANDWIDTH[d], nu=NU, solver=solver)
    started = time.perf_counter()
    fit = model.fit(Y)
    seconds = time.perf_counter() - started
    peak_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return {"seconds": seconds, "objective": fit.objective_, "components": int(fit.weights_.size),
            "sigma": fit.sigma_, "peak_mb": peak_kb / 1024.0}


def solve_in_subprocess(solver: str, n: int, d: int, timeout: float) -> dict | None:
    command = [sys.executable, "-m", "bench.density", "--child", solver, str(n), str(d)]
    try:
        done = subprocess.run(command, capture_output=True, text=True, timeout=timeout, check=True)
    except subprocess.TimeoutExpired:
        return None
    return json.loads(done.stdout.strip().splitlines()[-1])


def fit_table(sizes, dims, timeout: float) -> None:
    header = (f"{'d':>2} {'N':>6} {'dense s':>9} {'colgen s':>9} {'speed-up':>9} {'obj rel diff':>12} "
              f"{'S':>5} {'dense MB':>9} {'colgen MB':>10}")
    print(header)
    for d in dims:
        for n in sizes:
            dense = solve_in_subprocess("dense", n, d, timeout) if n <= DENSE_MAX_N else None
            colgen = solve_in_subprocess("colgen", n, d, timeout)
            if colgen is None:
                print(f"{d:>2} {n:>6}  colgen did not finish within {timeout:.0f} s")
                continue
            if dense is not None:
                ratio = f"{dense['seconds'] / colgen['seconds']:9.1f}"
                diff = f"{abs(colgen['objective'] - dense['objective']) / dense['objective']:12.1e}"
                dense_s, dense_mb = f"{dense['seconds']:9.2f}", f"{dense['peak_mb']:9.0f}"
            else:
                ratio, diff = f"{'—':>9}", f"{'—':>12}"
                dense_s = f"{'skipped' if n > DENSE_MAX_N else 'timeout':>9}"
                dense_mb = f"{'—':>9}"
            print(f"{d:>2} {n:>6} {dense_s} {colgen['seconds']:9.2f} {ratio} {diff} {colgen['components']:>5} "
                  f"{dense_mb} {colgen['peak_mb']:10.0f}", flush=True)


def demonstrations(rng: np.random.Generator, n_demos: int, length: int):
    """Planar random walks (x, y, heading) whose mode sets the turn rate: a small 3-D, 2-mode training set."""
    turn = {0: 0.0, 1: 0.4}
    demos = []
    for _ in range(n_demos):
        modes = rng.integers(0, 2, length)
        Z = np.zeros((length, 3))
        for t in range(1, length):
            heading = Z[t - 1, 2] + turn[int(modes[t - 1])] + rng.normal(0, 0.05)
            Z[t] = Z[t - 1] + [0.1 * np.cos(heading), 0.1 * np.sin(heading), 0.0]
            Z[t, 2] = heading
        Z += rng.normal(0, 0.01, Z.shape)
        demos.append((Z, modes))
    return demos


def evaluation_comparison(n_queries: int) -> None:
    from statsmodels.nonparametric.kernel_density import KDEMultivariateConditional

    from shared.models import HybridModel

    rng = np.random.default_rng(1)
    demos = demonstrations(rng, n_demos=8, length=150)
    bandwidth = np.array([0.08, 0.08, 0.1])
    model = HybridModel(bandwidth=bandwidth, nu=NU).fit(demos)
    mode = 0
    moves = [(Z[t + 1], Z[t]) for Z, C in demos for t in range(len(Z) - 1) if C[t] == mode]
    x_next, x = (np.array(a) for a in zip(*moves))
    with warnings.catch_warnings():  # statsmodels' own note about its future default RNG
        warnings.simplefilter("ignore", FutureWarning)
        kde = KDEMultivariateConditional(endog=x_next, exog=x, dep_type="ccc", indep_type="ccc",
                                         bw=np.concatenate([bandwidth, bandwidth]))
    queries = rng.choice(len(x), n_queries)
    q_next = x_next[queries] + rng.normal(0, 0.02, (n_queries, 3))
    q_prev = x[queries] + rng.normal(0, 0.02, (n_queries, 3))
    started = time.perf_counter()
    ours = model.state.density(q_next, q_prev, mode)
    ours_s = time.perf_counter() - started
    started = time.perf_counter()
    theirs = kde.pdf(endog_predict=q_next, exog_predict=q_prev)
    theirs_s = time.perf_counter() - started
    components = model.state.components(mode)["weights"].size
    agreement = np.median(np.abs(np.log(ours) - np.log(theirs)))
    print(f"\nPart 2: p(x'|x, m) for {n_queries} queries, 3-D state, one mode with {len(x)} training moves")
    print(f"  StateModel.density ({components} LP components): {ours_s * 1e3:9.1f} ms")
    print(f"  statsmodels KDEMultivariateConditional ({len(x)} kernels, same h): {theirs_s * 1e3:9.1f} ms")
    print(f"  speed-up {theirs_s / ours_s:.0f}x; median |log ratio| of the two estimates {agreement:.2f}")


#: the fit of part 3, run in a child whose sys.path starts with the tree of the code under test
FIT8_CHILD = """
import json, sys, time
import numpy as np
from shared import training
data = np.load(sys.argv[1])
pairs = [(data[f"Z{i}"], data[f"C{i}"]) for i in range(len(data.files) // 2)]
width = float(sys.argv[2]) * np.concatenate([Z for Z, _ in pairs]).std(axis=0)
params = training.resolve_params({"bandwidth": width.tolist(), "initial_mode": None, "periodic": []})
started = time.perf_counter()
model = training.build_model(params).fit(pairs)
seconds = time.perf_counter() - started
densities = {key: [meta["n_samples"], meta["components"], meta["objective"], meta["fit_seconds"]]
             for key, meta in model.metadata_["densities"].items()}
print(json.dumps({"seconds": seconds, "densities": densities}))
"""


def lander_demonstrations(n: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """The first ``n`` successful episodes of LunarLander-v3's shipped expert, seeds from 0."""
    from services.plant import experts

    expert, pairs, seed = experts.load(experts.TASKS["LunarLander-v3"]), [], 0
    while len(pairs) < n:
        run = experts.run_expert("LunarLander-v3", expert, seed)
        seed += 1
        if run.outcome == "success":
            pairs.append((run.observations[:-1], run.actions))
    return pairs


def fit8(n_demos: int, width: float, baseline: str, timeout: float) -> None:
    import pathlib
    import tempfile

    pairs = lander_demonstrations(n_demos)
    print(f"Part 3: HybridModel.fit on {n_demos} LunarLander-v3 demonstrations ({sum(len(C) for _, C in pairs)} "
          f"poses, 8 dimensions), hexapod preset, widths {width} x std; each fit in a fresh subprocess")
    root = pathlib.Path(__file__).resolve().parents[1]
    with tempfile.TemporaryDirectory() as scratch:
        demos = pathlib.Path(scratch) / "demos.npz"
        np.savez(demos, **{f"Z{i}": Z for i, (Z, _) in enumerate(pairs)},
                 **{f"C{i}": C for i, (_, C) in enumerate(pairs)})
        old_tree = pathlib.Path(scratch) / "baseline"
        old_tree.mkdir()
        archive = subprocess.run(["git", "-C", str(root), "archive", baseline, "shared"], capture_output=True,
                                 check=True).stdout
        subprocess.run(["tar", "-x", "-C", str(old_tree)], input=archive, check=True)
        runs = {}
        for name, tree in ((f"baseline {baseline}", old_tree), ("today", root)):
            done = subprocess.run([sys.executable, "-c", f"import sys; sys.path.insert(0, {str(tree)!r})\n"
                                   + FIT8_CHILD, str(demos), str(width)], capture_output=True, text=True,
                                  timeout=timeout, check=True, cwd=scratch)
            runs[name] = json.loads(done.stdout.strip().splitlines()[-1])
            print(f"  {name:20s} fit {runs[name]['seconds']:8.1f} s", flush=True)
    (old_name, old), (_, new) = runs.items()
    print(f"  speed-up {old['seconds'] / new['seconds']:.1f}x (target: today <= 60 s)")
    print(f"  {'density':12s} {'N':>6} {'S old':>6} {'S today':>8} {'objective old':>15} {'today':>15} {'rel diff':>9} "
          f"{'s old':>7} {'s today':>8}")
    for key, (n, s_old, obj_old, seconds_old) in old["densities"].items():
        _, s_new, obj_new, seconds_new = new["densities"][key]
        if obj_old is None:
            continue  # a kernel density: every pose at equal weight, no LP
        diff = abs(obj_new - obj_old) / max(abs(obj_old), 1e-300)
        print(f"  {key:12s} {n:6d} {s_old:6d} {s_new:8d} {obj_old:15.10g} {obj_new:15.10g} {diff:9.1e} "
              f"{seconds_old:7.1f} {seconds_new:8.1f}")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="250,500,1000,2000,5000,10000")
    parser.add_argument("--dims", default="3,6")
    parser.add_argument("--quick", action="store_true", help="sizes 250,500,1000 only")
    parser.add_argument("--timeout", type=float, default=600.0, help="seconds allowed per solve")
    parser.add_argument("--no-compare", action="store_true", help="skip part 2 (statsmodels comparison)")
    parser.add_argument("--no-pose", action="store_true", help="skip the pose-pair rows (many components)")
    parser.add_argument("--queries", type=int, default=2000)
    parser.add_argument("--child", nargs=3, metavar=("SOLVER", "N", "D"), help=argparse.SUPPRESS)
    parser.add_argument("--fit8", action="store_true", help="part 3 only: the hybrid model on 8-D demonstrations")
    parser.add_argument("--demos", type=int, default=30, help="part 3: demonstrations")
    parser.add_argument("--width", type=float, default=0.1, help="part 3: kernel width per dimension, times its std")
    parser.add_argument("--baseline", default="dbd993c", help="part 3: the commit whose shared/ is the baseline")
    args = parser.parse_args(argv)
    if args.fit8:
        fit8(args.demos, args.width, args.baseline, timeout=3600.0)
        return 0
    if args.child:
        solver, n, d = args.child
        print(json.dumps(solve_once(solver, int(n), int(d))))
        return 0
    sizes = [250, 500, 1000] if args.quick else [int(s) for s in args.sizes.split(",")]
    print(f"Part 1: fitting Eq. 9 (nu={NU}; mixture h={BANDWIDTH}; d=0 rows: pose pairs, h={POSE_BANDWIDTH.tolist()}, "
          "periodic headings); each case in a fresh subprocess")
    fit_table(sizes, [int(d) for d in args.dims.split(",")], args.timeout)
    if not args.no_pose:
        fit_table(POSE_SIZES, [0], args.timeout)
    if not args.no_compare:
        evaluation_comparison(args.queries)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Import time of the policy service's module, each import in a fresh interpreter, against its baselines.

    python -m bench.import_time [--runs 7] [--json]

Rows, in the same run and taking turns (one import of each row per round, so a busy spell slows them alike):

* ``service``: ``import services.policy.service`` (target: median at most 3 s);
* ``service_with_sklearn``: the same import with scikit-learn's estimators imported first, as
  ``shared/baselines.py`` did at module level before it deferred them to the first fit or rebuild of a baseline;
* ``service_cold``: the service's import with empty bytecode caches (``-X pycache_prefix`` on a new folder per
  run): every module compiled from source, installed packages too (pip compiles those at install), the worst case;
* ``numpy``: ``import numpy``, the floor every row pays.

Each figure is the time the child measured around its import statements (interpreter start-up excluded) and,
beside it, the child's wall time including start-up. Numba compiles nothing at import (every kernel is compiled
at its first call and cached on disk, ``cache=True``), so none of the rows compile.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

_TIMED = "import time; t = time.perf_counter(); {statement}; print(time.perf_counter() - t)"
ROWS = {
    "service": "import services.policy.service",
    "service_with_sklearn": ("import sklearn.ensemble, sklearn.mixture, sklearn.neighbors; "
                             "import services.policy.service"),
    "service_cold": "import services.policy.service",
    "numpy": "import numpy",
}


def time_import(statement: str, cold: bool) -> tuple[float, float]:
    """(seconds inside the child around ``statement``, the child's wall seconds) in a fresh interpreter."""
    with tempfile.TemporaryDirectory(prefix="mimic-pycache-") as cache:
        flags = ["-X", f"pycache_prefix={cache}"] if cold else []
        start = time.perf_counter()
        result = subprocess.run([sys.executable, *flags, "-c", _TIMED.format(statement=statement)],
                                capture_output=True, text=True, check=False)
        wall = time.perf_counter() - start
    if result.returncode != 0:
        raise RuntimeError(f"{statement!r} failed (exit {result.returncode}): {result.stderr.strip()[-500:]}")
    return float(result.stdout.strip().splitlines()[-1]), wall


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=7, help="imports per row (median reported)")
    parser.add_argument("--json", action="store_true", help="print the figures as JSON")
    args = parser.parse_args()
    if args.runs < 1:
        parser.error(f"--runs must be at least 1, got {args.runs}")
    times: dict[str, list[tuple[float, float]]] = {name: [] for name in ROWS}
    for _ in range(args.runs):
        for name, statement in ROWS.items():
            times[name].append(time_import(statement, cold=name.endswith("_cold")))
    summary = {
        name: {
            "import_median_s": statistics.median(t for t, _ in runs),
            "import_min_s": min(t for t, _ in runs),
            "import_max_s": max(t for t, _ in runs),
            "process_median_s": statistics.median(w for _, w in runs),
        }
        for name, runs in times.items()
    }
    load = os.getloadavg()
    if args.json:
        print(json.dumps({"runs": args.runs, "load_average": load, "rows": summary}, indent=2))
        return
    print(f"{args.runs} runs per row, load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} at the end")
    print(f"{'row':<22} {'import median':>14} {'min':>7} {'max':>7} {'process median':>15}")
    for name, row in summary.items():
        print(f"{name:<22} {row['import_median_s']:>12.2f} s {row['import_min_s']:>5.2f} s "
              f"{row['import_max_s']:>5.2f} s {row['process_median_s']:>13.2f} s")
    service = summary["service"]["import_median_s"]
    print(f"service / service_with_sklearn: {service / summary['service_with_sklearn']['import_median_s']:.2f}; "
          f"target: service median ≤ 3 s: {'met' if service <= 3.0 else 'NOT met'}")


if __name__ == "__main__":
    main()

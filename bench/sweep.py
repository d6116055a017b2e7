"""Trials per second of ``mimic sweep`` with 1 and 2 Dask workers and serially, in the same run, on the same fits.

    python -m bench.sweep [--repeat 3] [--runs 12] [--seeds 900-901] [--conditions nominal,dropout20] [--policies bayes] [--json]

The grid's fit units are fitted once, here, and handed to every run (scattered to the workers), so the figures
are the trials' alone. Each run gets a fresh folder and a warm cluster (every worker, and this process for the
serial runs, has run one trial of each condition and policy, compiling the kernels their paths take). The three
ways run in turn ``--repeat`` times and each way's rate is its best run (as ``timeit`` takes the minimum: other
work on the machine only ever slows a run). Printed: each run's trials per second, the ratio of 2 workers to 1
(target ≥ 1.8 on 2 cores), serial against 1 worker (target within 5 %), whether every run ended every trial the
same way, and the load average. With --json the last line is ``{"trials_per_s": {"1": x, "2": y}, "ratio": y / x,
"identical": true|false, "serial_trials_per_s": s, "serial_vs_1": s / x, "trials": N, "load_average": [...]}``.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

from services.commands.sweep import seed_range
from services.experiment import sweep

#: what decides a trial's record, without its timings
TIMINGS = ("seconds", "decision_ms_mean", "decision_ms_max")


def outcomes(folder: Path) -> dict:
    return {row["key"]: {k: v for k, v in row.items() if k not in TIMINGS} for row in sweep.grid_rows(folder)[2]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=12, help="trials per cell")
    parser.add_argument("--seeds", type=seed_range, default=(900, 901))
    parser.add_argument("--conditions", default="nominal,dropout20")
    parser.add_argument("--policies", default="bayes")
    parser.add_argument("--demos", type=int, default=10)
    parser.add_argument("--repeat", type=int, default=3, help="runs of each way, in turn; each way's best counts")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    grid = sweep.Grid(courses=("default",), conditions=tuple(args.conditions.split(",")), seeds=args.seeds,
                      policies=tuple(args.policies.split(",")), demos=(args.demos,), runs=args.runs)
    clock = time.monotonic()
    fits = sweep.fit_units(grid)
    print(f"{len(fits)} fit unit(s) fitted in {time.monotonic() - clock:.1f} s; {grid.size} trials per run")
    specs = sweep.trial_specs(grid, sweep.course_digests(grid.courses), sweep.code_version())
    warm = list({(spec.condition, spec.policy): spec for spec in specs}.values())

    def warm_up() -> None:
        for spec in warm:
            sweep.run_trial(spec, fits[spec.unit])

    rates: dict[str, float] = {}
    found: dict[str, dict] = {}
    runs_differ = False
    with tempfile.TemporaryDirectory() as scratch:
        for round_ in range(args.repeat):
            for name in ("1", "2", "serial"):
                folder = Path(scratch) / f"{name}-{round_}"
                if name == "serial":
                    warm_up()
                    result = sweep.run_sweep(grid, folder, fits=fits)
                else:
                    with sweep.local_client(int(name)) as client:
                        client.run(warm_up)
                        result = sweep.run_sweep(grid, folder, client=client, fits=fits)
                rate = round(result["ran"] / result["seconds"], 3)
                rates[name] = max(rates.get(name, 0.0), rate)
                ended = outcomes(folder)
                runs_differ |= found.setdefault(name, ended) != ended
                print(f"round {round_ + 1}, " + (f"{name} worker(s)" if name != "serial" else "serial"),
                      f": {result['ran']} trials in {result['seconds']} s, {rate} trials/s, load average "
                      f"{os.getloadavg()[0]:.1f}", sep="")
    identical = (found["1"] == found["2"] == found["serial"] and len(found["1"]) == grid.size
                 and not runs_differ)
    for name in ("1", "2"):
        for key, row in found["serial"].items():
            if found[name].get(key) != row:
                other = found[name].get(key) or {}
                print(f"differs with {name} worker(s): {row['condition']} seed {row['seed']} trial {row['trial']}: "
                      + ", ".join(f"{field} {row[field]} vs {other.get(field)}" for field in row
                                  if other.get(field) != row[field]))
    ratio, serial = rates["2"] / rates["1"], rates["serial"] / rates["1"]
    load = [round(value, 2) for value in os.getloadavg()]
    print(f"2 workers / 1 worker: {ratio:.2f}x (target >= 1.8); serial / 1 worker: {serial:.3f} (target within 5 %); "
          f"identical outcomes: {identical}; load average {load}")
    if args.json:
        print(json.dumps({"trials_per_s": {"1": rates["1"], "2": rates["2"]}, "ratio": round(ratio, 3),
                          "identical": identical, "serial_trials_per_s": rates["serial"],
                          "serial_vs_1": round(serial, 3), "trials": grid.size, "load_average": load}))


if __name__ == "__main__":
    main()

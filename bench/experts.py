"""Success rate of each shipped Gymnasium expert on its own (services/plant/experts).

    python -m bench.experts [--seeds 0-49] [--tasks CartPole-v1,...] [--json]

Per task: ``run_expert`` on every seed; the outcome counts (services.plant.experts.episode_outcome with the spec's
reward_threshold), how many episodes terminated and how many were truncated, the returns (mean, min) and the
episode length (mean). Needs ``mimic[gym]``.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from services.plant import experts


def seed_range(text: str) -> range:
    low, _, high = text.partition("-")
    return range(int(low), int(high or low) + 1)


def measure(task: str, seeds: range) -> dict:
    expert = experts.load(experts.TASKS[task])
    started = time.perf_counter()
    runs = [experts.run_expert(task, expert, seed) for seed in seeds]
    returns = np.array([run.episode_return for run in runs])
    return {"task": task, "episodes": len(runs),
            **{outcome: sum(run.outcome == outcome for run in runs) for outcome in experts.EPISODE_OUTCOME_NAMES},
            "terminated": sum(run.terminated for run in runs), "truncated": sum(run.truncated for run in runs),
            "return_mean": round(float(returns.mean()), 1), "return_min": round(float(returns.min()), 1),
            "steps_mean": round(float(np.mean([len(run.actions) for run in runs])), 1),
            "seconds": round(time.perf_counter() - started, 1)}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", default="0-49", help="first-last seed, inclusive")
    parser.add_argument("--tasks", default=",".join(experts.TASKS))
    parser.add_argument("--json", action="store_true", help="end with one JSON line of the rows")
    args = parser.parse_args(argv)
    seeds = seed_range(args.seeds)
    rows = []
    print(f"seeds {seeds.start}-{seeds.stop - 1}")
    print(f"{'task':16s} success failure timeout  terminated truncated  return mean / min  steps  seconds")
    for task in args.tasks.split(","):
        row = measure(task, seeds)
        rows.append(row)
        print(f"{task:16s} {row['success']:4d}/{row['episodes']} {row['failure']:6d} {row['timeout']:7d}  "
              f"{row['terminated']:10d} {row['truncated']:9d}  {row['return_mean']:8.1f} / {row['return_min']:7.1f}  "
              f"{row['steps_mean']:5.0f}  {row['seconds']:7.1f}")
    if args.json:
        print(json.dumps({"rows": rows}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

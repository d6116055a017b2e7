"""Time of one Bayesian policy decision on the hexapod: kernel mode densities against the LP's (the baseline).

    python -m bench.policy [--course default] [--seed 0] [--repeats 3] [--json]

Set-up: the experiment's training parameters (the default "hexapod" preset, shared/training.py) on 10 expert
demonstrations of the course, once with ``mode_density="kernel"`` (the experiment's choice) and once with
``"lp"`` (Eq. 9, the paper); ``BayesConfig()`` (300 particles, "sample" propagation). Each repeat replays the
measured poses of the first demonstration through a fresh policy and times every ``act``. Printed: the mode
model's kernel count and the median / 95th percentile step time for both.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from services.courses import load_course
from services.experiment import offline
from services.policy.policies import BayesConfig


def time_steps(policies, poses: np.ndarray, repeats: int) -> np.ndarray:
    times = []
    for repeat in range(repeats):
        policy = policies.make("bayes")
        policy.reset(poses[0], policies.initial_mode, seed=repeat)
        for pose in poses:
            start = time.perf_counter()
            policy.act(pose)
            times.append(time.perf_counter() - start)
    return np.array(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--course", default="default")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()

    course = load_course(args.course)
    demos = offline.expert_demonstrations(course, n=10, seed=args.seed)
    poses = demos.pairs[0][0]
    rows = {}
    for estimator in ("kernel", "lp"):
        policies = offline.train(demos.pairs, config=BayesConfig(), training={"mode_density": estimator})
        times = time_steps(policies, poses, args.repeats)
        kernels = sum(mix.n_components for mix in policies.bundle.model.mode.mixtures_.values())
        rows[estimator] = {"mode_kernels": kernels, "steps": len(times),
                           "median_ms": round(1e3 * float(np.median(times)), 2),
                           "p95_ms": round(1e3 * float(np.percentile(times, 95)), 2)}
        print(f"mode_density={estimator:6s} (baseline: lp)  {kernels:4d} mode kernels  "
              f"step median {rows[estimator]['median_ms']:6.2f} ms  p95 {rows[estimator]['p95_ms']:6.2f} ms  "
              f"({len(times)} steps)")
    if args.json:
        print(json.dumps({"course": args.course, "seed": args.seed, "results": rows}))


if __name__ == "__main__":
    main()

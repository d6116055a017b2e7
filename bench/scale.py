"""Cost of one Bayesian decision against the number of demonstrations, truncated kernels against exact ones.

    python -m bench.scale [--demos 10,30,100] [--course default] [--seed 0] [--repeats 3] [--json]

Set-up, per size: that many expert demonstrations of the course (``offline.expert_demonstrations``), the default
training preset (``offline.train``: a kernel on every decision pose, so the mode model grows with the data) and
``BayesConfig()`` (its ``FilterConfig()``: 300 particles, "sample" propagation). Each repeat replays the measured poses of the first
demonstration through a fresh policy, whose filter sums its kernels within ``TRUNCATION_WIDTHS`` of each
particle (shared/filter/kernels.py), and through a twin whose filter sums every kernel (``truncation=None``).
Before each pose the twin takes the policy's particles, modes and random stream, so both decide on the same
particles with the same draws; the policy goes on with its own decision.

Printed per size: the mode model's kernels, the training seconds, the median and 95th percentile decision time
(truncated, and the exact twin's), and the share of decisions identical to the exact one; then the median at
the largest size over the median at the smallest. With --json the last line is
``{"rows": [{"demos", "decision_ms_median", "decision_ms_p95", "train_s", "identical_share"}, ...], ...}``.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from services.courses import load_course
from services.experiment import offline
from shared.policy import BayesPolicy


def exact_twin(policy: BayesPolicy, pose, initial_mode: int, seed: int) -> BayesPolicy:
    """A policy like ``policy`` (not yet reset) whose filter sums every kernel, reset as ``policy`` is."""
    twin = BayesPolicy(policy.model, policy.config, policy.coverage)
    twin.reset(pose, initial_mode, seed=seed)
    twin.filter_.config = twin.filter_.config.replace(truncation=None)
    twin.filter_.reset(pose, initial_mode)
    return twin


def take_state(twin: BayesPolicy, policy: BayesPolicy) -> None:
    """The twin takes the policy's particles, modes, random stream and coverage memory."""
    source, target = policy.filter_, twin.filter_
    for name in ("particles_", "mode_columns_", "mode_belief_", "history_"):
        setattr(target, name, getattr(source, name).copy())
    target.t_, target.done_ = source.t_, source.done_
    target.rng_.bit_generator.state = source.rng_.bit_generator.state  # the generator its proposal draws from
    twin.distance_, twin.helped_ = policy.distance_, policy.helped_


def replay(policies, poses: np.ndarray, repeats: int) -> dict:
    """Decision times (s) of the truncated policy and of its exact twin, and whether each decision agreed."""
    truncated, exact, same = [], [], []
    for repeat in range(repeats):
        policy = policies.make("bayes")
        policy.reset(poses[0], policies.initial_mode, seed=repeat)
        twin = exact_twin(policy, poses[0], policies.initial_mode, seed=repeat)
        for pose in poses:
            take_state(twin, policy)
            start = time.perf_counter()
            reference = twin.act(pose)
            exact.append(time.perf_counter() - start)
            start = time.perf_counter()
            decision = policy.act(pose)
            truncated.append(time.perf_counter() - start)
            same.append(decision.mode == reference.mode)
    return {"truncated": np.array(truncated), "exact": np.array(exact), "same": np.array(same)}


def _ms(times: np.ndarray, q: float) -> float:
    return round(1e3 * float(np.percentile(times, q)), 2)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--demos", default="10,30,100", help="comma-separated numbers of demonstrations")
    parser.add_argument("--course", default="default")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--repeats", type=int, default=3, help="replays of the first demonstration per size")
    parser.add_argument("--json", action="store_true", help="end with one JSON line of the figures")
    args = parser.parse_args(argv)

    course = load_course(args.course)
    rows, exact_rows = [], []
    for n in (int(v) for v in args.demos.split(",")):
        demos = offline.expert_demonstrations(course, n=n, seed=args.seed)
        start = time.perf_counter()
        policies = offline.train(demos.pairs)
        train_s = time.perf_counter() - start
        kernels = sum(mix.n_components for mix in policies.bundle.model.mode.mixtures_.values())
        run = replay(policies, demos.pairs[0][0], args.repeats)
        row = {"demos": n, "decision_ms_median": _ms(run["truncated"], 50), "decision_ms_p95": _ms(run["truncated"], 95),
               "train_s": round(train_s, 2), "identical_share": round(float(run["same"].mean()), 4)}
        rows.append(row)
        exact_rows.append({"demos": n, "decision_ms_median": _ms(run["exact"], 50),
                           "decision_ms_p95": _ms(run["exact"], 95)})
        print(f"{n:4d} demos ({len(demos.pairs)} reached the goal) {kernels:5d} mode kernels  train {train_s:6.1f} s  "
              f"decision median {row['decision_ms_median']:6.2f} ms p95 {row['decision_ms_p95']:6.2f} ms  "
              f"exact {exact_rows[-1]['decision_ms_median']:6.2f} / {exact_rows[-1]['decision_ms_p95']:6.2f} ms  "
              f"identical {100 * row['identical_share']:.1f} % of {len(run['same'])}")
    ratio = rows[-1]["decision_ms_median"] / rows[0]["decision_ms_median"]
    print(f"decision median at {rows[-1]['demos']} / at {rows[0]['demos']} demonstrations: {ratio:.2f} "
          "(target <= 1.5; identical decisions target >= 99.5 %)")
    if args.json:
        print(json.dumps({"rows": rows, "exact_rows": exact_rows, "ratio": round(ratio, 3)}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

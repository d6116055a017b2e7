"""Time of one Bayesian policy decision on the hexapod, against the decision without this wave's additions.

    python -m bench.policy [--course default] [--seed 0] [--repeats 5] [--json]

Set-up: the default training preset ("hexapod", shared/training.py) on 10 expert demonstrations of the course and
``BayesConfig()`` (its ``FilterConfig()``: 300 particles, "sample" propagation). Each repeat replays the measured poses of the first
demonstration through a fresh policy and times every ``act``; the rows take turns, one replay each, so a busy spell
of the machine slows them alike. Rows, all in the same run:

* ``current``: the preset and config as they are (moves applied where the robot is, the coverage fail-safe and
  the step guard on the course's map on);
* ``without_coverage``: the same, the coverage fail-safe switched off (``coverage_help=False``): what it costs;
* ``without_lookahead``: the same, the guard's look one step ahead switched off (``GuardConfig.lookahead=False``);
* ``guard_before_32``: the same, the guard as before issue #32 (one pooled margin, one step error for both gaits,
  the reading noise taken for slip: ``GuardConfig(directional=False, per_gait=False, noise=False)``);
* ``without_guard``: the same, the step guard switched off (``BayesConfig.guard=None``): what the guard costs;
* ``baseline``: absolute moves (``state_moves="absolute"``), no fail-safe and no guard: the decision as it was
  before the fail-safe work (its known-command re-propagation cannot be switched off and is in every row);
* ``lp_mode``: the paper's Eq. 9 mode densities instead of a kernel on every decision pose.

Printed: the mode model's kernel count, the median and 95th percentile step time, current / baseline and
current / guard_before_32.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from services.courses import load_course
from services.experiment import offline
from shared.policy import BayesConfig

ROWS = {
    "current": ({}, {}),
    "without_coverage": ({}, {"coverage_help": False}),
    "without_lookahead": ({}, {"guard": {"lookahead": False}}),
    "guard_before_32": ({}, {"guard": {"directional": False, "per_gait": False, "noise": False}}),
    "without_guard": ({}, {"guard": None}),
    "baseline": ({"state_moves": "absolute"}, {"coverage_help": False, "guard": None}),
    "lp_mode": ({"mode_density": "lp"}, {}),
}


def time_replay(policies, course, poses: np.ndarray, seed: int) -> list[float]:
    """Seconds of each ``act`` while a fresh Bayesian policy replays ``poses``."""
    policy = policies.make("bayes")
    policy.reset(poses[0], policies.initial_mode, seed=seed, course=course)
    times = []
    for pose in poses:
        start = time.perf_counter()
        policy.act(pose)
        times.append(time.perf_counter() - start)
    return times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--course", default="default")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()

    course = load_course(args.course)
    demos = offline.expert_demonstrations(course, n=10, seed=args.seed)
    poses = demos.pairs[0][0]
    trained = {name: offline.train(demos.pairs, config=BayesConfig.from_dict(config), training=training)
               for name, (training, config) in ROWS.items()}
    times: dict[str, list[float]] = {name: [] for name in ROWS}
    for repeat in range(args.repeats):  # the rows take turns, so a busy spell of the machine slows them all alike
        for name, policies in trained.items():
            times[name] += time_replay(policies, course, poses, seed=repeat)
    rows = {}
    for name, policies in trained.items():
        kernels = sum(mix.n_components for mix in policies.bundle.model.mode.mixtures_.values())
        rows[name] = {"mode_kernels": kernels, "steps": len(times[name]),
                      "median_ms": round(1e3 * float(np.median(times[name])), 2),
                      "p95_ms": round(1e3 * float(np.percentile(times[name], 95)), 2)}
        print(f"{name:17s} {kernels:4d} mode kernels  step median {rows[name]['median_ms']:6.2f} ms  "
              f"p95 {rows[name]['p95_ms']:6.2f} ms  ({len(times[name])} steps)")
    ratio = rows["current"]["median_ms"] / rows["baseline"]["median_ms"]
    before = rows["current"]["median_ms"] / rows["guard_before_32"]["median_ms"]
    print(f"current / baseline (median): {ratio:.2f}  (target <= 1.5)")
    print(f"current / guard_before_32 (median): {before:.2f}  (target <= 1.5)")
    if args.json:
        print(json.dumps({"course": args.course, "seed": args.seed, "results": rows, "ratio": round(ratio, 3),
                          "ratio_before_32": round(before, 3)}))


if __name__ == "__main__":
    main()

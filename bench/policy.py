"""Time of one Bayesian policy decision: on the hexapod against the decision without this wave's additions, or
(``--robots``) on every robot description.

    python -m bench.policy [--course default] [--seed 0] [--repeats 5] [--json]
    python -m bench.policy --robots [--course default] [--seed 0] [--repeats 5] [--json]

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

``--robots`` (issue #28: does the decision stay affordable as the state grows?) times the same decision, in one
run and with the same ``FilterConfig()`` for every row, on each robot description, each fitted on 10 expert
demonstrations (the successful ones) and replaying the measured states of its first one:

* ``hexapod`` (3 dims): the ``current`` row above, step guard on the course's map;
* ``hexapod_without_guard``: the same with ``guard=None``. The pipe and the Gymnasium robots have no map and so no
  guard: this row, not ``hexapod``, is the like-for-like 3-dim decision;
* ``pipe`` (1 dim, paper §4): the demonstrator (``shared.pipe.PipeOperator``) on the pipe plant
  (services/plant/pipe.py), the ``PIPE`` description's widths and measurement model;
* ``cartpole`` (CartPole-v1, 4 dims), ``acrobot`` (Acrobot-v1, 6), ``lunarlander`` (LunarLander-v3, 8): the
  shipped experts' runs, fitted as ``services.experiment.gym_offline.train`` fits them (widths learned from the
  demonstrations, no guard).

Printed per robot: dims, modes, mode-model kernels, state-model components, guard, median and 95th percentile
decision time; and the 8-dim / 3-dim ratios of the medians (lunarlander against hexapod, hexapod_without_guard
and the 4-dim cartpole). ``--json`` adds the filter settings and the fitting time.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from services.courses import load_course
from services.experiment import gym_offline, offline
from services.plant.pipe import PipeSim
from shared.filter import FilterConfig
from shared.pipe import PipeOperator
from shared.policy import BayesConfig, TrainedPolicies
from shared.robot import PIPE

ROWS = {
    "current": ({}, {}),
    "without_coverage": ({}, {"coverage_help": False}),
    "without_lookahead": ({}, {"guard": {"lookahead": False}}),
    "guard_before_32": ({}, {"guard": {"directional": False, "per_gait": False, "noise": False}}),
    "without_guard": ({}, {"guard": None}),
    "baseline": ({"state_moves": "absolute"}, {"coverage_help": False, "guard": None}),
    "lp_mode": ({"mode_density": "lp"}, {}),
}

#: the Gymnasium rows of ``--robots``: row name -> env id
GYM_ROBOTS = {"cartpole": "CartPole-v1", "acrobot": "Acrobot-v1", "lunarlander": "LunarLander-v3"}
#: the ratios ``--robots`` reports: name -> (numerator row, denominator row), on the median decision time
ROBOT_RATIOS = {"lunarlander/hexapod": ("lunarlander", "hexapod"),
                "lunarlander/hexapod_without_guard": ("lunarlander", "hexapod_without_guard"),
                "lunarlander/cartpole": ("lunarlander", "cartpole")}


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


def summarise(times: list[float]) -> dict:
    """The step count, median and 95th percentile (ms) of decision times ``times`` (s)."""
    return {"steps": len(times), "median_ms": round(1e3 * float(np.median(times)), 2),
            "p95_ms": round(1e3 * float(np.percentile(times, 95)), 2)}


def kernel_counts(policies: TrainedPolicies) -> tuple[int, int]:
    """The Bayesian model's mode-model kernels and state-model components, over every mode."""
    model = policies.bundle.model
    return (sum(mix.n_components for mix in model.mode.mixtures_.values()),
            sum(mix.n_components for mix in model.state.mixtures_.values()))


def ratios(rows: dict, pairs: dict) -> dict:
    """``{name: median of numerator row / median of denominator row}`` for ``pairs`` (name -> the two rows)."""
    return {name: round(rows[top]["median_ms"] / rows[bottom]["median_ms"], 3) for name, (top, bottom) in pairs.items()}


class _PipeDemonstrator:
    """The pipe's demonstrator (``shared.pipe.PipeOperator``) as ``offline.expert_demonstrations`` drives an expert:
    it acts on the measured pose (x, 0, 0), as the teleop service's does, and has nothing to reset."""

    def __init__(self):
        self.operator = PipeOperator()

    def reset(self, seed=None) -> None:
        pass

    def act(self, pose, height=None) -> int:
        return self.operator.act(pose, height)


def robot_setups(course, seed: int, filter_config: FilterConfig, demos: int = 10) -> dict:
    """Row name -> (policies, course or None, the measured states of the first demonstration) for every row of
    ``--robots`` (module docstring), each fitted on ``demos`` expert demonstrations (the successful ones) and
    deciding with ``filter_config``."""
    hexapod = offline.expert_demonstrations(course, n=demos, seed=seed)
    bundle = offline.train(hexapod.pairs).bundle  # one fit, two configs: the rows differ only in the guard
    setups = {"hexapod": (TrainedPolicies(bundle, BayesConfig(filter=filter_config)), course, hexapod.pairs[0][0]),
              "hexapod_without_guard": (TrainedPolicies(bundle, BayesConfig(filter=filter_config, guard=None)), course,
                                        hexapod.pairs[0][0])}
    # the pipe's plant measures (x, 0, 0); its state is x alone (shared.robot.PIPE.state_of_pose)
    pipe = offline.expert_demonstrations(None, n=demos, seed=seed, sim=PipeSim(), expert=_PipeDemonstrator())
    pairs = [(Z[:, :PIPE.n_dims], C) for Z, C in pipe.pairs]
    setups["pipe"] = (offline.train(pairs, config=BayesConfig(filter=filter_config, guard=None), robot=PIPE), None,
                      pairs[0][0])
    for name, env_id in GYM_ROBOTS.items():
        task = gym_offline.GymTask(env_id)
        found = gym_offline.demonstrations(task, n=demos, seed=seed)
        setups[name] = (gym_offline.train(task, found.pairs, seed=seed, filter=filter_config), None, found.pairs[0][0])
    return setups


def robots_table(args) -> None:
    """``--robots``: the decision time on every robot description (module docstring)."""
    course = load_course(args.course)
    filter_config = FilterConfig()
    clock = time.monotonic()
    setups = robot_setups(course, args.seed, filter_config)
    fitted = time.monotonic() - clock
    times: dict[str, list[float]] = {name: [] for name in setups}
    for repeat in range(args.repeats):  # the rows take turns, so a busy spell of the machine slows them all alike
        for name, (policies, row_course, states) in setups.items():
            times[name] += time_replay(policies, row_course, states, seed=repeat)
    rows = {}
    for name, (policies, row_course, states) in setups.items():
        model, config = policies.bundle.model, policies.make("bayes").config
        mode_kernels, state_kernels = kernel_counts(policies)
        rows[name] = {"robot": policies.bundle.robot.name, "dims": int(model.n_dims_), "modes": len(model.modes_),
                      "demonstrations": len(policies.bundle.lineage.demos),
                      "mode_kernels": mode_kernels, "state_kernels": state_kernels,
                      "guard": row_course is not None and config.guard is not None, **summarise(times[name])}
    print(f"{'robot':22s} dims modes  mode kernels  state kernels  guard  median ms    p95 ms  steps")
    for name, row in rows.items():
        print(f"{name:22s} {row['dims']:4d} {row['modes']:5d} {row['mode_kernels']:13d} {row['state_kernels']:14d} "
              f"{'yes' if row['guard'] else 'no':>6s} {row['median_ms']:10.2f} {row['p95_ms']:9.2f} {row['steps']:6d}")
    found = ratios(rows, ROBOT_RATIOS)
    for name, value in found.items():
        print(f"{name} (median): {value:.2f}" + ("" if name.endswith("cartpole") else "  (target <= 3)"))
    print("the hexapod's decision includes its step guard on the course's map; the pipe and the Gymnasium robots "
          "have no map and no guard: hexapod_without_guard is the like-for-like 3-dim row")
    if args.json:
        print(json.dumps({"course": args.course, "seed": args.seed, "repeats": args.repeats,
                          "filter": filter_config.to_dict(), "fit_seconds": round(fitted, 1), "results": rows,
                          "ratios": found}))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--course", default="default")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--robots", action="store_true",
                        help="time the decision on every robot description instead of the hexapod's rows")
    args = parser.parse_args()
    if args.robots:
        robots_table(args)
        return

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
        kernels = kernel_counts(policies)[0]
        rows[name] = {"mode_kernels": kernels, **summarise(times[name])}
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

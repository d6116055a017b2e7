"""Writes the decision-replay data the replay test checks (tests/unit/test_decision_replay.py).

    python tests/data/replay/record.py     # rewrite tests/data/replay/*.msgpack (only when decisions may change; name scenarios to write only those)

For each scenario (a shipped course and a stress condition), 10 expert demonstrations are fitted into a bundle
and every policy kind runs a few in-process trials; every step's input to the policy (the measured pose or none,
and its lag) and its decision (mode, help reason, the majority share and the mode probabilities) are stored beside
the bundle, so the test replays the same inputs through today's code and asserts the same decisions.
"""

from __future__ import annotations

import sys
from pathlib import Path

import msgpack
import numpy as np

from services.experiment import offline, stress
from services.plant.sim import HexapodSim
from services.courses import load_course

HERE = Path(__file__).resolve().parent
#: (file name, course, stress condition, trials per policy, seed)
SCENARIOS = (
    ("default-nominal", "default", "nominal", 4, 3),
    ("long-nominal", "long", "nominal", 3, 5),
    ("mirrored-nominal", "mirrored", "nominal", 3, 7),
    ("default-dropout20", "default", "dropout20", 4, 11),
    ("default-slip", "default", "slip2.5x", 4, 13),
    ("long-mocap5x", "long", "mocap5x", 3, 17),
    ("long-demos3", "long", "demos3", 4, 19),
    ("mirrored-occluded", "mirrored", "occluded", 3, 23),
    ("west-slip", "tests/data/courses/west.toml", "slip2.5x", 6, 825),
)


def record(name: str, course_name: str, condition: str, runs: int, seed: int) -> dict:
    course = load_course(course_name)
    ready = stress.setup(course, condition, runs=runs, demos=10, seed=seed)
    sim = HexapodSim(course, conditions=ready.plant)
    seeds = offline.trial_seeds(seed, runs)
    trials = []
    for kind in ("bayes", "knn", "gmm", "bc"):
        found = offline.run_trials(lambda: ready.policies.make(kind), course, ready.starts, seed=seed, sim=sim)
        for trial, trial_seed in zip(found, seeds):
            inputs = [None if np.isnan(p).any() else [float(v) for v in p] for p in trial.poses[:len(trial.decisions)]]
            trials.append({
                "policy": kind, "seed": int(trial_seed), "outcome": trial.outcome,
                "lag": int(sim.conditions.latency_steps), "inputs": inputs,
                "decisions": [[d.mode, d.help_reason, d.agreement, sorted(d.probabilities.items())]
                              for d in trial.decisions],
            })
    return {"scenario": name, "course": course_name, "condition": condition, "seed": seed,
            "initial_mode": ready.policies.initial_mode, "bundle": ready.policies.bundle.to_bytes(),
            "trials": trials}


def main() -> int:
    wanted = set(sys.argv[1:])
    for scenario in SCENARIOS:
        if wanted and scenario[0] not in wanted:
            continue
        data = record(*scenario)
        (HERE / f"{scenario[0]}.msgpack").write_bytes(msgpack.packb(data, use_bin_type=True))
        outcomes = [t["outcome"] for t in data["trials"]]
        print(scenario[0], len(data["bundle"]), "bytes", outcomes, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""The fail-safe's validation (issue #32): the Bayesian policy's outcomes beside the scripted expert's on the same
starts and plant faults, per stress condition, over courses and seeds, with 95 % Wilson intervals.

    python -m bench.failsafe [--courses default,long,mirrored,tests/data/courses/south.toml,...]
                             [--seeds 9100-9109] [--conditions nominal,slip2.5x,...] [--runs 10] [--json]

Each (course, seed) is ``mimic stress --policies bayes`` on that course and seed (``services.experiment.stress``:
the same demonstrations, fits, starts and trial code), the expert row included. Printed per condition: Bayesian
success / collision / help / timeout, the expert's, and the 95 % Wilson interval of the Bayesian collision rate;
then every cell (course, seed, condition) that misses a target of issue #32: a Bayesian collision, success under
``slip2.5x`` or ``mocap5x`` more than 2 of 10 below the expert's own, fewer than 9 of 10 in any other condition.
The defaults are seeds no setting was tuned on (the tuning seeds were 9000–9010 on default and long).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time

from services.courses import load_course
from services.experiment import stress

DEFAULT_COURSES = ("default", "long", "mirrored", "tests/data/courses/south.toml", "tests/data/courses/west.toml")
#: the conditions whose Bayesian success is held to the expert's own, within this many goals of 10
AGAINST_EXPERT, EXPERT_GAP = ("slip2.5x", "mocap5x"), 2
#: Bayesian goals of 10 every other condition needs
FLOOR = 9


def wilson(k: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """The 95 % Wilson score interval of a rate of ``k`` in ``n``."""
    if n == 0:
        return (0.0, 1.0)
    p = k / n
    centre, half = p + z * z / (2 * n), z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return (max(0.0, (centre - half) / (1 + z * z / n)), min(1.0, (centre + half) / (1 + z * z / n)))


def seed_range(text: str) -> list[int]:
    """``"9100-9104"`` -> [9100, ..., 9104]; ``"7,9"`` -> [7, 9]."""
    seeds: list[int] = []
    for part in text.split(","):
        low, _, high = part.partition("-")
        seeds += list(range(int(low), int(high or low) + 1))
    if not seeds:
        raise ValueError(f"no seeds in {text!r}")
    return seeds


def misses(condition: str, bayes: dict, expert: dict, runs: int) -> list[str]:
    """What a cell of ``runs`` trials misses of issue #32's targets (empty: none)."""
    found = []
    if bayes["collision"]:
        found.append(f"{bayes['collision']} collision(s)")
    if condition in AGAINST_EXPERT:
        if bayes["success"] < expert["success"] - EXPERT_GAP * runs / 10:
            found.append(f"success {bayes['success']} against the expert's {expert['success']}")
    elif bayes["success"] < FLOOR * runs / 10:
        found.append(f"success {bayes['success']} of {runs}")
    return found


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--courses", default=",".join(DEFAULT_COURSES))
    parser.add_argument("--seeds", default="9100-9104")
    parser.add_argument("--conditions", default=",".join(stress.CONDITIONS))
    parser.add_argument("--runs", type=int, default=10)
    parser.add_argument("--demos", type=int, default=10)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    conditions = stress.parse_conditions(args.conditions)
    totals = {name: {kind: dict.fromkeys(("success", "collision", "help", "timeout"), 0)
                     for kind in ("bayes", stress.EXPERT)} for name in conditions}
    cells, clock = [], time.monotonic()
    for source in args.courses.split(","):
        course = load_course(source)
        for seed in seed_range(args.seeds):
            result = stress.run_stress(course, conditions, runs=args.runs, demos=args.demos, seed=seed,
                                       policies=("bayes",), course_source=source)
            for name, row in result["conditions"].items():
                for kind, counts in row.items():
                    for column, value in counts.items():
                        totals[name][kind][column] += value
                missed = misses(name, row["bayes"], row[stress.EXPERT], args.runs)
                cells.append({"course": source, "seed": seed, "condition": name, "bayes": row["bayes"],
                              "expert": row[stress.EXPERT], "misses": missed})
                print(f"{source} {seed} {name}: bayes {'/'.join(map(str, row['bayes'].values()))}, expert "
                      f"{'/'.join(map(str, row[stress.EXPERT].values()))}{'  MISSES: ' + '; '.join(missed) if missed else ''}",
                      file=sys.stderr, flush=True)
    print("condition     bayes s/c/h/t      expert s/c/h/t     Bayesian collision rate (95 % Wilson)")
    summary = {}
    for name, row in totals.items():
        n = sum(row["bayes"].values())
        low, high = wilson(row["bayes"]["collision"], n)
        summary[name] = {**row, "trials": n, "collision_ci": [round(low, 5), round(high, 5)]}
        print(f"{name:12s}  {'/'.join(map(str, row['bayes'].values())):17s}  "
              f"{'/'.join(map(str, row[stress.EXPERT].values())):17s}  [{low:.4f}, {high:.4f}] of {n}")
    trials = sum(entry["trials"] for entry in summary.values())
    collisions = sum(entry["bayes"]["collision"] for entry in summary.values())
    low, high = wilson(collisions, trials)
    missed = [cell for cell in cells if cell["misses"]]
    print(f"all: {collisions} Bayesian collisions in {trials} trials, 95 % interval [{low:.5f}, {high:.5f}]; "
          f"{len(missed)} of {len(cells)} cells miss a target; {time.monotonic() - clock:.0f} s")
    for cell in missed:
        print(f"  {cell['course']} seed {cell['seed']} {cell['condition']}: {'; '.join(cell['misses'])}")
    if args.json:
        print(json.dumps({"conditions": summary, "trials": trials, "collisions": collisions,
                          "collision_ci": [round(low, 5), round(high, 5)], "missed": missed,
                          "seconds": round(time.monotonic() - clock, 1)}))


if __name__ == "__main__":
    main()

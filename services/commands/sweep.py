"""``mimic sweep [--robots hexapod] [--courses LIST] [--conditions LIST] [--seeds A-B] [--policies LIST]
[--demos LIST] [--runs 10] [--out DIR] [--workers N | --scheduler tcp://HOST:8786 | --serial] [--json]`` and
``mimic sweep --summarize DIR [--json]``: a grid of stress trials on Dask (services/experiment/sweep.py).

Every robot × course × condition × seed × policy × demos cell runs ``--runs`` trials of ``mimic stress``'s trial
code (policy ``expert``: the scripted expert on the same starts and plant faults, stress's ``expert`` row), by default on a local Dask cluster of one worker process per core, on an existing cluster with
``--scheduler`` (started with ``dask scheduler`` and ``dask worker tcp://HOST:8786``), or in this process with
``--serial``; the outcomes are the same in all three. Each finished trial is stored in ``DIR/trials/``: run the
same command again after a Ctrl-C or a crash and only the missing trials run. At the end ``DIR`` holds
``trials.csv`` (one row per trial), ``summary.json`` (per cell and per condition and policy: counts and the 95 %
Wilson interval of the failure rate, a collision on the hexapod) and ``failure.png``. ``--json`` prints as the
last line ``{"cells": [{"robot", "course", "condition", "policy", "demos", "seed", "trials", "success",
"failure", "help", "timeout", "failure_ci": [low, high]}, ...], "trials": N, "seconds": S}``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from services.commands.experiment import course_argument, KINDS, policy_list, positive

#: ``services.experiment.sweep.SWEEP_POLICIES`` spelled out: the policies and the scripted expert on the same starts
POLICIES = (*KINDS, "expert")
#: ``services.experiment.sweep.FAILURE_OUTCOME``'s robots, spelled out so the parser needs no import of the trial code
ROBOTS = ("hexapod",)


def seed_range(text: str) -> tuple[int, ...]:
    """``--seeds``: ``A-B`` (inclusive), a single seed, or comma-separated ones of either (``1-3,7``)."""
    seeds: list[int] = []
    try:
        for part in (p.strip() for p in text.split(",") if p.strip()):
            low, _, high = part.partition("-") if not part.startswith("-") else (part, "", "")
            first, last = int(low), int(high) if high else int(low)
            if last < first:
                raise ValueError
            seeds += range(first, last + 1)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected seeds as A-B, A or a comma-separated list of them, got {text!r}")
    if not seeds or len(set(seeds)) != len(seeds):
        raise argparse.ArgumentTypeError(f"expected distinct seeds, got {text!r}")
    return tuple(seeds)


def course_list(text: str) -> tuple[str, ...]:
    courses = tuple(dict.fromkeys(course_argument(part.strip()) for part in text.split(",") if part.strip()))
    if not courses:
        raise argparse.ArgumentTypeError(f"expected a comma-separated list of courses, got {text!r}")
    return courses


def name_list(allowed: tuple[str, ...], what: str):
    def parse(text: str) -> tuple[str, ...]:
        names = tuple(dict.fromkeys(part.strip() for part in text.split(",") if part.strip()))
        unknown = [name for name in names if name not in allowed]
        if unknown or not names:
            raise argparse.ArgumentTypeError(f"{what} must be a comma-separated subset of {','.join(allowed)}, "
                                             f"got {text!r}")
        return names
    return parse


def count_list(text: str) -> tuple[int, ...]:
    counts = tuple(dict.fromkeys(positive(part.strip()) for part in text.split(",") if part.strip()))
    if not counts:
        raise argparse.ArgumentTypeError(f"expected a comma-separated list of positive integers, got {text!r}")
    return counts


def scheduler_address(text: str) -> str:
    if not text.startswith(("tcp://", "tls://", "ws://", "wss://", "inproc://")):
        raise argparse.ArgumentTypeError(f"expected a Dask scheduler address such as tcp://HOST:8786, got {text!r}")
    return text


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from services.experiment.stress import CONDITIONS

    conditions = tuple(CONDITIONS)
    parser.add_argument("--robots", type=name_list(ROBOTS, "--robots"), default=ROBOTS,
                        help=f"comma-separated robots (default and only one so far: {','.join(ROBOTS)})")
    parser.add_argument("--courses", type=course_list, default=("default",),
                        help="comma-separated shipped course names or course TOML files (default: default)")
    parser.add_argument("--conditions", type=name_list(conditions, "--conditions"), default=conditions,
                        help=f"comma-separated subset of {','.join(conditions)} (default: all)")
    parser.add_argument("--seeds", type=seed_range, default=(0,), help="master seeds, e.g. 900-904 (default: 0)")
    parser.add_argument("--policies", type=lambda text: policy_list(text, POLICIES), default=POLICIES,
                        help=f"comma-separated (default: {','.join(POLICIES)}; expert: the scripted expert "
                             "driving the same starts through the same plant faults)")
    parser.add_argument("--demos", type=count_list, default=(10,),
                        help="comma-separated demonstration counts (default: 10; demos3 uses 3)")
    parser.add_argument("--runs", type=positive, default=10, help="trials per cell (default: %(default)s)")
    parser.add_argument("--out", type=Path, default=Path("out/sweep"),
                        help="directory of the trial records and results (default: %(default)s)")
    where = parser.add_mutually_exclusive_group()
    where.add_argument("--workers", type=positive, default=None,
                       help="worker processes of the local Dask cluster (default: one per core)")
    where.add_argument("--scheduler", type=scheduler_address, default=None,
                       help="an existing Dask cluster's scheduler, e.g. tcp://HOST:8786")
    where.add_argument("--serial", action="store_true", help="run every trial in this process, without Dask")
    parser.add_argument("--summarize", type=Path, default=None, metavar="DIR",
                        help="print the table of the sweep in DIR (finished or running) and run nothing")
    parser.add_argument("--json", action="store_true", help="print one JSON object as the last line")


def format_table(summary: dict) -> str:
    """The cells, then the cells pooled per condition and policy: success / failure / help / timeout of the trials
    done, and the failure rate's 95 % Wilson interval."""
    from services.experiment.sweep import pooled

    def line(values) -> str:
        return "| " + " | ".join(str(value) for value in values) + " |"

    def counts(cell: dict) -> list:
        low, high = cell["failure_ci"]
        return [cell["trials"], f"{cell['success']}/{cell['failure']}/{cell['help']}/{cell['timeout']}",
                f"{100 * low:.1f}–{100 * high:.1f} %"]

    head = ["trials", "success/failure/help/timeout", "failure 95 % CI"]
    lines = [line(["robot", "course", "condition", "policy", "demos", "seed", *head]), "|---" * 9 + "|"]
    for cell in summary["cells"]:
        lines.append(line([cell["robot"], cell["course"], cell["condition"], cell["policy"], cell["demos"],
                           cell["seed"], *counts(cell)]))
    lines += ["", line(["condition", "policy", *head]), "|---" * 5 + "|"]
    lines += [line([group["condition"], group["policy"], *counts(group)]) for group in pooled(summary["cells"])]
    lines.append(f"\n{summary['trials']} of {summary['expected']} trials done")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    import contextlib
    import json
    import sys

    from services.experiment import figures, sweep

    if args.summarize is not None:
        try:
            summary = sweep.summarize(args.summarize)
        except ValueError as error:
            print(f"mimic sweep: {error}", file=sys.stderr)
            return 1
        print(format_table(summary))
        if args.json:
            print(json.dumps({"cells": summary["cells"], "trials": summary["trials"]}))
        return 0

    from tqdm import tqdm

    try:
        grid = sweep.Grid(courses=args.courses, conditions=args.conditions, seeds=args.seeds, policies=args.policies,
                          demos=args.demos, runs=args.runs, robots=args.robots)
    except ValueError as error:
        print(f"mimic sweep: {error}", file=sys.stderr)
        return 2
    bars: list[tqdm] = []

    def progress(done: int, total: int) -> None:
        if not bars:  # made at the first call, so a resumed sweep's rate counts only the trials run now
            bars.append(tqdm(total=total, initial=done, unit="trial", desc="mimic sweep", file=sys.stderr,
                             dynamic_ncols=True, smoothing=0.1))
        bars[0].update(done - bars[0].n)

    with contextlib.ExitStack() as stack:
        stack.callback(lambda: [bar.close() for bar in bars])
        if args.serial:
            client = None
        elif args.scheduler:
            from distributed import Client

            print(f"mimic sweep: connecting to {args.scheduler}", file=sys.stderr, flush=True)
            client = stack.enter_context(Client(args.scheduler, timeout="30s"))
        else:
            client = stack.enter_context(sweep.local_client(args.workers))
        try:
            result = sweep.run_sweep(grid, args.out, client=client, progress=progress)
        except (RuntimeError, ValueError) as error:
            print(f"mimic sweep: {error}", file=sys.stderr)
            return 1
    figures.sweep_failure_rates(sweep.pooled(result["cells"]), args.out / "failure.png")
    print(format_table(result))
    if args.json:
        print(json.dumps({"cells": result["cells"], "trials": result["trials"], "seconds": result["seconds"]}))
    return 0

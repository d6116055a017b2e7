"""``mimic record --demos 10 [--course NAME|FILE] [--data DIR] [--seed S] [--json]``: record expert demonstrations.

Uses the services already running on ``--endpoint`` (found by their liveliness tokens) and starts, for the
duration of the command, whichever of router, plant, logger and teleop is missing. Demonstration i resets the
plant with seed S + i, the expert teleop drives it, and the logger writes one MCAP file; the paths are printed
at the end (``--json``: one object with ``files`` and per-demo ``outcome``). Progress goes to stderr.

The plant and the expert are deterministic per seed, so a seed recorded twice gives the same demonstration
twice (which the trainer leaves out). Without ``--seed`` the seeds continue after the highest one the logger
lists for this robot and course; a ``--seed`` range that repeats a recorded seed is refused.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from services.commands.experiment import course_argument


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--demos", type=int, default=10, help="number of demonstrations (default: %(default)s)")
    parser.add_argument("--course", type=course_argument, default="default",
                        help="shipped course name or a course TOML file (default: %(default)s)")
    parser.add_argument("--data", type=Path, default=Path(os.environ.get("MIMIC_DATA_DIR", "data")),
                        help="data directory of a logger started by this command (default: %(default)s)")
    parser.add_argument("--seed", type=int, default=None,
                        help="seed of the first demonstration (default: the one after the highest seed recorded of "
                        "this course; a seed recorded already is refused)")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    parser.add_argument("--endpoint", default=os.environ.get("MIMIC_ZENOH_CONNECT", "tcp/127.0.0.1:7447"),
                        help="router endpoint (default: %(default)s)")
    parser.add_argument("--robot", default=os.environ.get("MIMIC_ROBOT", "hex1"), help="robot id")
    parser.add_argument("--demo-timeout", type=float, default=300.0, help="seconds allowed per demonstration")


def run(args: argparse.Namespace) -> int:
    import zenoh

    from services.clients.bus import locate_files, logger_listing, record_demonstrations, recorded_seeds
    from services.launcher import RECORDING_SERVICES, Supervisor, running_services
    from services.security.local import SECRETS_SUBDIR, LocalSecrets
    from services.zenoh_util import client_config, query_json
    from shared import keys
    from shared.demos import next_seeds

    if args.demos < 1:
        print("mimic record: --demos must be at least 1", file=sys.stderr)
        return 2
    # the running services' secrets are the data directory's (`mimic up` made them); none there: an open bus,
    # unless nothing runs yet and the services this command starts get fresh ones
    secrets = LocalSecrets.load_if_made(args.data / SECRETS_SUBDIR)
    try:
        running = running_services(args.endpoint, args.robot, None if secrets is None else secrets.auth("experiment"))
    except RuntimeError as error:
        print(f"mimic record: {error} (--data {args.data})", file=sys.stderr)
        return 1
    if not running:  # the router this command starts knows the robot's plant and teleop logins
        secrets = LocalSecrets.load_or_create(args.data / SECRETS_SUBDIR, [args.robot])
    missing = [name for name in RECORDING_SERVICES if name not in running]
    if secrets is not None and args.robot not in secrets.robots and {"plant", "teleop"} & set(missing):
        print(f"mimic record: the running router knows no plant or teleop login for {args.robot} (its secrets in "
              f"{args.data / SECRETS_SUBDIR} are for {secrets.robots}): start `mimic up --robot {args.robot}`",
              file=sys.stderr)
        return 1
    with Supervisor(args.endpoint, args.robot, args.data, extra_env={"MIMIC_COURSE": args.course}, echo=False,
                    restart=True, secrets=secrets) as group:
        try:
            if missing:
                print(f"mimic record: starting {', '.join(missing)} on {args.endpoint}", file=sys.stderr)
                group.start(missing)
                group.wait_alive(timeout=60.0)
            if "logger" in running:
                print("mimic record: using the running logger (its data directory, not --data)", file=sys.stderr)
            with zenoh.open(client_config([args.endpoint], wait_seconds=10.0, auth=group.client_auth)) as session:
                recorded = recorded_seeds(logger_listing(session, timeout=60.0, required=True), args.robot,
                                          args.course)
                if args.seed is None:
                    seeds = next_seeds(recorded, args.demos)
                    if recorded:
                        print(f"mimic record: {len(recorded)} seed(s) of {args.course!r} recorded already; "
                              f"continuing from seed {seeds[0]}", file=sys.stderr)
                else:
                    seeds = [args.seed + i for i in range(args.demos)]
                    repeated = sorted(recorded.intersection(seeds))
                    if repeated:
                        print(f"mimic record: course {args.course!r} was recorded with seed(s) {_ranges(repeated)} "
                              f"already (recorded: {_ranges(sorted(recorded))}); the same seed gives the same "
                              f"demonstration, which training leaves out. Leave --seed out to continue from seed "
                              f"{max(recorded) + 1}, or start at a seed not recorded", file=sys.stderr)
                        return 2
                results = record_demonstrations(session, args.robot, args.course, seeds, args.demo_timeout)
                locate_files(session, args.robot, results)
                write_errors = [reply.get("write_error") for reply in
                                query_json(session, keys.stats_key(args.robot, "logger")) if reply.get("write_error")]
        except (RuntimeError, zenoh.ZError) as error:
            print(f"\nmimic record: {error}", file=sys.stderr)
            if "plant" in running and "unknown course" in str(error):
                print(f"mimic record: the running plant loads a course file only when it starts (a path named on the "
                      f"bus is never opened): start the services with `mimic up --course {args.course}`, or record "
                      f"on a router of its own (--endpoint)", file=sys.stderr)
            return 1
    files = [str(Path(result["file"]).resolve()) if result["file"] else None for result in results]
    for error in write_errors:
        print(f"mimic record: the logger could not write: {error}", file=sys.stderr)
    if args.json:
        print(json.dumps({
            "files": files,
            "logger_write_errors": write_errors,
            "demos": [{"file": f, "id": r["id"], "episode": r["episode"], "seed": r["seed"], "outcome": r["outcome"],
                       "steps": r["steps"], "lost": r["lost"]} for f, r in zip(files, results)],
        }))
    else:
        for file, result in zip(files, results):
            print(f"{result['outcome']:<10} {result['steps']:>4} steps  seed {result['seed']:<6} {file}")
    return 0 if all(files) else 1


def _ranges(seeds: list[int]) -> str:
    """``[0, 1, 2, 5]`` as ``0-2, 5``: sorted seeds in runs."""
    runs: list[list[int]] = []
    for seed in seeds:
        if runs and seed == runs[-1][1] + 1:
            runs[-1][1] = seed
        else:
            runs.append([seed, seed])
    return ", ".join(str(a) if a == b else f"{a}-{b}" for a, b in runs)

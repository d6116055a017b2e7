"""``mimic record --demos 10 [--course NAME] [--data DIR] [--seed S] [--json]``: record expert demonstrations.

Uses the services already running on ``--endpoint`` (found by their liveliness tokens) and starts, for the
duration of the command, whichever of router, plant, logger and teleop is missing. Demonstration i resets the
plant with seed S + i, the expert teleop drives it, and the logger writes one MCAP file; the paths are printed
at the end (``--json``: one object with ``files`` and per-demo ``outcome``). Progress goes to stderr.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--demos", type=int, default=10, help="number of demonstrations (default: %(default)s)")
    parser.add_argument("--course", default="default", help="course name (default: %(default)s)")
    parser.add_argument("--data", type=Path, default=Path(os.environ.get("MIMIC_DATA_DIR", "data")),
                        help="data directory of a logger started by this command (default: %(default)s)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the first demonstration (default: %(default)s)")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    parser.add_argument("--endpoint", default=os.environ.get("MIMIC_ZENOH_CONNECT", "tcp/127.0.0.1:7447"),
                        help="router endpoint (default: %(default)s)")
    parser.add_argument("--robot", default=os.environ.get("MIMIC_ROBOT", "hex1"), help="robot id")
    parser.add_argument("--demo-timeout", type=float, default=300.0, help="seconds allowed per demonstration")


def _progress(done: int, total: int, note: str) -> None:
    width = 30
    filled = width * done // max(total, 1)
    sys.stderr.write(f"\rrecording [{'#' * filled}{'.' * (width - filled)}] {done}/{total} {note:<12}")
    if done == total:
        sys.stderr.write("\n")
    sys.stderr.flush()


def _running_services(endpoint: str, robot: str) -> set[str]:
    """Services alive on ``endpoint`` for ``robot``; empty when no router answers there."""
    import zenoh

    from services.launcher import alive_services
    from services.zenoh_util import client_config

    try:
        with zenoh.open(client_config([endpoint], wait_seconds=1.0)) as session:
            return alive_services(session, robot) | {"router"}
    except zenoh.ZError:
        return set()


def record(session, robot: str, course: str, seeds: list[int], demo_timeout: float) -> list[dict]:
    """Run one demonstration per seed; returns ``{seed, outcome, reset_seq, steps}`` per demonstration."""
    import zenoh

    from shared import keys, messages

    events = session.declare_subscriber(keys.events_key(robot), zenoh.handlers.FifoChannel(1024))
    results = []
    try:
        for i, seed in enumerate(seeds):
            _progress(i, len(seeds), "")
            request = messages.encode(messages.ResetRequest(course=course, seed=seed))
            replies = list(session.get(keys.reset_key(robot), payload=request, timeout=10.0))
            if not replies or replies[0].ok is None:
                reason = replies[0].err.payload.to_bytes().decode(errors="replace") if replies else "no plant answered"
                raise RuntimeError(f"reset of demonstration {i} failed: {reason}")
            first_seq = messages.decode(replies[0].ok.payload.to_bytes(), messages.ResetReply).pose.seq
            reset_seq, outcome, steps = None, None, 0
            deadline = time.monotonic() + demo_timeout
            while outcome is None:
                if time.monotonic() > deadline:
                    raise RuntimeError(f"demonstration {i} did not end within {demo_timeout:.0f} s")
                sample = events.try_recv()
                if sample is None:
                    time.sleep(0.01)
                    continue
                event = messages.decode(sample.payload.to_bytes(), messages.Event)
                if event.kind == "reset" and event.detail.get("pose_seq") == first_seq:
                    reset_seq = event.seq
                elif reset_seq is not None and event.kind in messages.TERMINAL_EVENT_KINDS:
                    outcome, steps = event.kind, int(event.detail.get("steps", 0))
            results.append({"seed": seed, "outcome": outcome, "reset_seq": reset_seq, "steps": steps})
            _progress(i + 1, len(seeds), outcome)
    finally:
        events.undeclare()
    return results


def locate_files(session, robot: str, results: list[dict], since: float, timeout: float = 10.0) -> None:
    """Add each demonstration's MCAP ``file`` from the logger's ``mimic/demos`` listing (retrying until the
    logger has closed them all)."""
    from services.zenoh_util import query_json
    from shared import keys

    deadline = time.monotonic() + timeout
    while True:
        listing = [entry for reply in query_json(session, keys.DEMOS_KEY) for entry in reply]
        by_reset = {
            int(entry["reset_seq"]): entry["path"]
            for entry in listing
            if entry.get("robot") == robot and entry.get("reset_seq", "").isdigit()
            and float(entry.get("started", 0)) >= since and entry.get("complete") is True
        }
        for result in results:
            result["file"] = by_reset.get(result["reset_seq"])
        if all(result["file"] for result in results) or time.monotonic() > deadline:
            return
        time.sleep(0.2)


def run(args: argparse.Namespace) -> int:
    import zenoh

    from services.launcher import SERVICES, Supervisor
    from services.zenoh_util import client_config

    if args.demos < 1:
        print("mimic record: --demos must be at least 1", file=sys.stderr)
        return 2
    running = _running_services(args.endpoint, args.robot)
    missing = [name for name in SERVICES if name not in running]
    since = time.time()
    with Supervisor(args.endpoint, args.robot, args.data, extra_env={"MIMIC_COURSE": args.course}, echo=False) as group:
        try:
            if missing:
                print(f"mimic record: starting {', '.join(missing)} on {args.endpoint}", file=sys.stderr)
                group.start(missing)
                group.wait_alive(timeout=60.0)
            if "logger" in running:
                print("mimic record: using the running logger (its data directory, not --data)", file=sys.stderr)
            with zenoh.open(client_config([args.endpoint], wait_seconds=10.0)) as session:
                seeds = [args.seed + i for i in range(args.demos)]
                results = record(session, args.robot, args.course, seeds, args.demo_timeout)
                locate_files(session, args.robot, results, since)
        except (RuntimeError, zenoh.ZError) as error:
            print(f"\nmimic record: {error}", file=sys.stderr)
            return 1
    files = [str(Path(result["file"]).resolve()) if result["file"] else None for result in results]
    if args.json:
        print(json.dumps({
            "files": files,
            "demos": [{"file": f, "seed": r["seed"], "outcome": r["outcome"], "steps": r["steps"]}
                      for f, r in zip(files, results)],
        }))
    else:
        for file, result in zip(files, results):
            print(f"{result['outcome']:<10} {result['steps']:>4} steps  seed {result['seed']:<6} {file}")
    return 0 if all(files) else 1

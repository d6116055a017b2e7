"""Fuzz the trainer's REST API from its own OpenAPI schema and count server errors (target: 0).

    python -m bench.schemathesis_trainer [--examples 40] [--seed 0]

Starts ``python -m services.trainer`` on a free loopback port with two synthetic demonstrations (so valid
POSTs really queue fits), loads ``/openapi.json`` with schemathesis and, for every operation, sends
``--examples`` generated requests in each of schemathesis' modes: positive (schema-valid) and negative
(schema-violating). Prints the status codes per operation, the number of 5xx responses and whether the
server survived.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from collections import Counter
from pathlib import Path

import httpx
import numpy as np
import schemathesis
from hypothesis import HealthCheck, given, seed, settings
from hypothesis.errors import Unsatisfiable
from schemathesis import GenerationMode

from services.launcher import interrupt
from tests.integration._trainer_fixtures import free_port, synthetic_demo, wait_for_port, write_demo


def fuzz_operation(operation, mode: GenerationMode, base_url: str, examples: int, rng_seed: int) -> Counter:
    """Status-code counts of ``examples`` generated calls to one operation."""
    statuses: Counter = Counter()

    @seed(rng_seed)
    @settings(max_examples=examples, deadline=None, database=None, suppress_health_check=list(HealthCheck))
    @given(case=operation.as_strategy(generation_mode=mode))
    def call(case) -> None:
        statuses[case.call(base_url=base_url, timeout=30).status_code] += 1

    try:
        call()
    except Unsatisfiable:  # nothing to violate (e.g. negative mode of an operation without inputs)
        pass
    return statuses


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--examples", type=int, default=40, help="generated requests per operation and mode")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)

    with tempfile.TemporaryDirectory() as tmp:
        data_dir = Path(tmp)
        rng = np.random.default_rng(args.seed)
        for episode in range(2):
            write_demo(data_dir, *synthetic_demo(rng), episode=episode)
        port = free_port()
        log_path = data_dir / "trainer.log"
        server = subprocess.Popen(
            [sys.executable, "-m", "services.trainer", "--port", str(port), "--data-dir", str(data_dir),
             "--zenoh-connect", "", "--log-level", "WARNING"],
            stdout=subprocess.DEVNULL,
            stderr=log_path.open("w"),
        )
        try:
            wait_for_port(port, timeout=60)
            base_url = f"http://127.0.0.1:{port}"
            schema = schemathesis.openapi.from_url(f"{base_url}/openapi.json")
            total: Counter = Counter()
            print(f"{'operation':<36} {'mode':<9} {'calls':>5}  status codes")
            for result in schema.get_all_operations():
                operation = result.ok()
                for mode in (GenerationMode.POSITIVE, GenerationMode.NEGATIVE):
                    statuses = fuzz_operation(operation, mode, base_url, args.examples, args.seed)
                    total.update(statuses)
                    codes = " ".join(f"{code}x{n}" for code, n in sorted(statuses.items()))
                    print(f"{operation.label:<36} {mode.value:<9} {sum(statuses.values()):>5}  {codes}")
            alive = server.poll() is None
            jobs = httpx.get(f"{base_url}/v1/training-jobs", timeout=30).json()["data"]
        finally:
            interrupt([server], 30)
        tracebacks = log_path.read_text().count("Traceback")
    server_errors = sum(n for code, n in total.items() if code >= 500)
    print(f"requests: {sum(total.values())}  server errors (5xx): {server_errors}  (target: 0)")
    print(f"server still running after the fuzzing: {alive}; tracebacks in its log: {tracebacks}")
    outcomes = Counter(job["status"] for job in jobs)
    print(f"training jobs accepted: {len(jobs)}  by status at the end: {dict(outcomes)}")
    for job in [job for job in jobs if job["error"]][:5]:
        print(f"  failed: {job['error'][:100]}  request: {job['request']}")
    return 0 if server_errors == 0 and alive else 1


if __name__ == "__main__":
    sys.exit(main())

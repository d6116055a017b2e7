"""`mimic sweep` on real Dask clusters: the same trials with 1 worker, 2 workers and --serial; a worker killed
mid-sweep loses nothing; a sweep interrupted (Ctrl-C, then SIGKILL) and run again ends with exactly the trials of
an uninterrupted one."""

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from services.experiment import sweep
from services.launcher import free_port, interrupt, spawn

from ._compose import SWEEP_SERVICES

pytestmark = pytest.mark.slow  # local and compose-style Dask clusters, sweeps killed and rerun

#: one fit unit (dropout20 keeps the nominal demonstrations); 12 trials
GRID = sweep.Grid(courses=("default",), conditions=("nominal", "dropout20"), seeds=(5,), policies=("bayes", "bc"),
                  demos=(3,), runs=3)
#: what decides a trial's record, without its timings
TIMINGS = ("seconds", "decision_ms_mean", "decision_ms_max")


def outcomes(folder) -> dict:
    return {row["key"]: {k: v for k, v in row.items() if k not in TIMINGS} for row in sweep.grid_rows(folder)[2]}


@pytest.fixture(scope="module")
def serial(tmp_path_factory):
    """The grid's trials run serially: the reference, with its fits for the runs that reuse them."""
    folder, fits = tmp_path_factory.mktemp("serial"), {}
    sweep.run_sweep(GRID, folder, fits=fits)
    found = outcomes(folder)
    assert len(found) == GRID.size
    return found, fits


@pytest.mark.parametrize("workers", [1, 2])
def test_one_and_two_workers_give_the_trials_of_a_serial_sweep(serial, workers, tmp_path):
    with sweep.local_client(workers) as client:
        assert len(client.scheduler_info()["workers"]) == workers
        result = sweep.run_sweep(GRID, tmp_path, client=client)  # fits as tasks on the cluster
    assert result["ran"] == GRID.size and outcomes(tmp_path) == serial[0]


def test_fits_given_for_several_units_reach_each_its_own_trials(tmp_path):
    grid = sweep.Grid(courses=("default",), conditions=("nominal",), seeds=(5, 6), policies=("bayes",), demos=(3,),
                      runs=2)
    fits = sweep.fit_units(grid)
    sweep.run_sweep(grid, tmp_path / "serial", fits=fits)
    with sweep.local_client(2) as client:
        sweep.run_sweep(grid, tmp_path / "dask", client=client, fits=fits)  # scattered, not refitted
    found = outcomes(tmp_path / "dask")
    assert found == outcomes(tmp_path / "serial") and len(found) == 4
    starts = {(row["seed"], row["start_x"]) for row in found.values()}
    assert len(starts) == 4  # each seed's own starts


def test_a_killed_worker_loses_nothing(serial, tmp_path):
    killed = []
    with sweep.local_client(2) as client:
        pids = client.run(os.getpid)

        def kill_one(done: int, total: int) -> None:
            if done == 2 and not killed:  # the other trials are queued or running on both workers
                victim = sorted(pids.values())[0]
                os.kill(victim, signal.SIGKILL)
                killed.append(victim)

        result = sweep.run_sweep(GRID, tmp_path, client=client, progress=kill_one)
        assert killed and killed[0] not in client.run(os.getpid).values()  # the nanny started a new worker
    assert result["ran"] == GRID.size and outcomes(tmp_path) == serial[0]


def test_a_cluster_started_as_the_compose_profile_starts_it_runs_the_sweep(serial, tmp_path):
    """``dask scheduler`` and ``dask worker`` with the compose file's arguments and environment (ports moved to a free
    one on loopback), and ``mimic sweep --scheduler``."""
    port = free_port()
    scheduler = SWEEP_SERVICES["dask-scheduler"]["command"]
    scheduler = [*scheduler[:scheduler.index("--host")], "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"]
    worker = [part.replace("tcp://dask-scheduler:8786", f"tcp://127.0.0.1:{port}")
              for part in SWEEP_SERVICES["dask-worker"]["command"]]
    env = {**os.environ, **SWEEP_SERVICES["dask-worker"]["environment"]}
    bin_dir = os.path.dirname(sys.executable)
    processes = [spawn([os.path.join(bin_dir, scheduler[0]), *scheduler[1:]], stderr=subprocess.DEVNULL)]
    try:
        processes += [spawn([os.path.join(bin_dir, worker[0]), *worker[1:]], env=env, stderr=subprocess.DEVNULL)
                      for _ in range(2)]
        command = [*_sweep_command(tmp_path), "--scheduler", f"tcp://127.0.0.1:{port}"]
        command.remove("--workers"), command.remove("2")
        done = subprocess.run(command, capture_output=True, text=True, timeout=300)
    finally:
        interrupt(processes[::-1], grace=10.0)
    assert done.returncode == 0, done.stderr[-3000:]
    assert outcomes(tmp_path) == serial[0]


def _sweep_command(folder) -> list[str]:
    return [sys.executable, "-m", "services.cli", "sweep", "--conditions", ",".join(GRID.conditions), "--seeds", "5",
            "--policies", ",".join(GRID.policies), "--demos", "3", "--runs", str(GRID.runs), "--workers", "2",
            "--out", str(folder), "--json"]


def _stop_after(folder, records: int, sig: int, timeout: float = 240.0) -> subprocess.CompletedProcess:
    """Start the sweep, send ``sig`` once ``records`` trials are stored, and wait for it to end."""
    process = subprocess.Popen(_sweep_command(folder), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + timeout
    while len(sweep.TrialStore(folder).keys()) < records:
        assert process.poll() is None, process.stderr.read()[-2000:]
        assert time.monotonic() < deadline, "the sweep stored too few trials in time"
        time.sleep(0.02)
    process.send_signal(sig)
    stdout, stderr = process.communicate(timeout=60)
    return subprocess.CompletedProcess(process.args, process.returncode, stdout, stderr)


def test_a_sweep_interrupted_and_run_again_ends_with_exactly_the_trials_of_an_uninterrupted_one(serial, tmp_path):
    first = _stop_after(tmp_path, 2, signal.SIGINT)
    assert first.returncode == 130 and "mimic sweep: interrupted" in first.stderr and "Traceback" not in first.stderr
    after_interrupt = len(sweep.TrialStore(tmp_path).keys())
    killed = _stop_after(tmp_path, after_interrupt + 2, signal.SIGKILL)
    assert killed.returncode == -signal.SIGKILL
    stored = len(sweep.TrialStore(tmp_path).keys())
    assert 2 <= after_interrupt < stored < GRID.size  # each run was stopped part way
    done = subprocess.run(_sweep_command(tmp_path), capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    result = json.loads(done.stdout.strip().splitlines()[-1])
    assert set(result) == {"cells", "trials", "seconds"} and result["trials"] == GRID.size
    assert outcomes(tmp_path) == serial[0]
    assert len((tmp_path / "trials.csv").read_text().splitlines()) == GRID.size + 1
    assert "of 12 trials done" in done.stdout and "12 of 12 trials done" in done.stdout
    for cell in result["cells"]:
        assert set(cell) == {"robot", "course", "condition", "policy", "demos", "seed", "trials", "success", "failure",
                             "help", "timeout", "failure_ci"}
    assert (tmp_path / "failure.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    summary = subprocess.run([sys.executable, "-m", "services.cli", "sweep", "--summarize", str(tmp_path), "--json"],
                             capture_output=True, text=True, timeout=60)
    assert summary.returncode == 0 and json.loads(summary.stdout.splitlines()[-1])["cells"] == result["cells"]

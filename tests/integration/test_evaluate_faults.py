"""``mimic evaluate`` loses nothing when a service it uses dies: a trainer SIGKILLed mid-run is waited for (the
result is still written), a logger SIGKILLed mid-run has its trials recorded again once it is back, and a trial
left unrecorded is named in the output and the exit code."""

from __future__ import annotations

import json
import os
import signal
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from services.clients.trainer import TrainerClient
from services.courses import load_course
from services.experiment import offline
from services.experiment.runner import stack_robots
from services.launcher import Supervisor
from services.recordings import list_recordings
from services.security.local import SECRETS_SUBDIR, LocalSecrets

from ._trainer_fixtures import free_port, wait_for_port, write_demo
from .conftest import Streamed, child_serving, wait_for


@pytest.fixture
def trained(tmp_path):
    """A router and a trainer (not restarted: the tests do that) on a secured bus, with a model fitted by the
    trainer on three expert demonstrations of the default course written as recordings."""
    data = tmp_path / "data"
    secrets = LocalSecrets.create(data / SECRETS_SUBDIR, robots=stack_robots("hex1"))  # as `mimic up` makes them
    for i, (Z, C) in enumerate(offline.expert_demonstrations(load_course("default"), n=3, seed=0).pairs):
        write_demo(data, np.asarray(Z), np.asarray(C)[:-1], episode=i, course="default", seed=i)
    endpoint, port = f"tcp/127.0.0.1:{free_port()}", free_port()
    with Supervisor(endpoint, "hex1", data, extra_env={"MIMIC_PORT": str(port)}, echo=False,
                    secrets=secrets) as group:
        group.start(["router"])
        group.wait_alive(30)
        group.start(["trainer"])
        group.wait_alive(60)
        wait_for_port(port)
        url = f"http://127.0.0.1:{port}"
        with TrainerClient(url, token=secrets.trainer_token) as trainer:
            model_id = trainer.train({})
        yield group, data, url, model_id


def _evaluate(group, data, url, model_id, out, runs: int) -> Streamed:
    return Streamed([sys.executable, "-m", "services.cli", "evaluate", "--model", model_id, "--runs", str(runs),
                     "--policies", "bayes", "--endpoint", group.endpoint, "--trainer", url, "--data", str(data),
                     "--out", str(out), "--json"])


def test_evaluate_waits_for_a_trainer_killed_mid_run_and_writes_its_result(trained, tmp_path):
    group, data, url, model_id = trained
    out = tmp_path / "out"
    run = _evaluate(group, data, url, model_id, out, runs=1)
    try:
        wait_for(lambda: run.said("loaded by the policy"), 120, "the policy to load the model")
        trainer = group.children["trainer"]
        os.kill(trainer.pid, signal.SIGKILL)
        trainer.wait(10)
        # the trainer stays down until evaluate says it waits for it (before the change it failed right there)
        wait_for(lambda: run.said("waiting up to") or run.process.poll() is not None, 120, "evaluate to wait")
        time.sleep(1.0)
        group.start(["trainer"])
        code = run.wait(timeout=120)
    finally:
        run.kill()
    log = "".join(run.err)
    assert code == 0, log[-3000:]
    assert f"trainer at {url} unreachable" in log
    result = json.loads((out / "result.json").read_text())
    assert result["model_id"] == model_id and len(result["trials"]["bayes"]) == 1
    assert result["replay_identical"] is not None  # the bundle was fetched for Fig. 8 after the restart
    assert result["missing_recordings"] == [] and all(result["recordings"]["bayes"])


def test_evaluate_records_again_the_trials_a_killed_logger_lost_and_says_what_it_could_not(trained, tmp_path):
    group, data, url, model_id = trained
    out = tmp_path / "out"
    runs = 3
    run = _evaluate(group, data, url, model_id, out, runs=runs)
    try:
        wait_for(lambda: run.said("bayes trial 1/"), 240, "the first trial")
        logger = wait_for(lambda: child_serving(run.pid, "logger", "hex1-bayes"), 10, "the evaluation's logger")
        os.kill(logger, signal.SIGKILL)
        code = run.wait(timeout=300)
    finally:
        run.kill()
    log = "".join(run.err)
    assert "logger exited with code -9; restarting it" in log, log[-3000:]
    result = json.loads((out / "result.json").read_text())  # written whatever became of the recordings
    files = result["recordings"]["bayes"]
    assert len(files) == runs
    if code == 0:  # every trial recorded: each file complete and sound, one per trial
        assert result["missing_recordings"] == [] and all(files), log[-3000:]
        complete = {r.path.name for r in list_recordings(data, "hex1-bayes") if r.complete and r.problem is None}
        assert {Path(path).name for path in files} <= complete and len(set(files)) == runs
    else:  # what was lost is named, in the JSON and on stderr
        assert code == 1 and result["missing_recordings"], log[-3000:]
        assert "not recorded: " + ", ".join(result["missing_recordings"]) in log
        assert [f"bayes trial {i + 1}" for i, path in enumerate(files) if path is None] == result["missing_recordings"]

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

import pytest

from services.recordings import list_recordings

from .conftest import Streamed, child_serving, wait_for

pytestmark = pytest.mark.slow  # a model trained through the trainer, then mimic evaluate with a service killed mid-run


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

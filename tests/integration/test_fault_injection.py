"""Fault injection: ``mimic experiment`` with one service killed (SIGKILL) in each phase — recording, training,
imitating. Every run ends (exit 0, every trial with an outcome), the supervisor restarts the victim, and everything
finished reads back intact: each complete recording, the model. Kills covered elsewhere: the plant and logger
while recording, the policy while imitating (test_recovery.py), the router while idle (test_faults.py)."""

from __future__ import annotations

import json
import os
import signal
import sys
import time

import pytest

from services.recordings import list_recordings
from services.security.local import SECRETS_SUBDIR, LocalSecrets
from services.trainer.store import ModelStore
from shared.bundle import ModelBundle

from .conftest import Streamed, child_serving, descendants, running, wait_for

RUNS = 2
#: (phase, service, robot whose service it is, the stderr line that says the phase is under way)
CASES = [
    ("recording", "teleop", "hex1", "recording"),
    ("recording", "router", "hex1", "recording"),
    ("training", "trainer", "hex1", "training on"),
    # the second trial starts as the first one's line is printed
    ("imitating", "plant", "hex1-bayes", "bayes trial 1/"),
    ("imitating", "logger", "hex1-bayes", "bayes trial 1/"),
    ("imitating", "router", "hex1", "bayes trial 1/"),
]


@pytest.mark.slow
@pytest.mark.parametrize(("phase", "service", "robot", "cue"), CASES, ids=[f"{c[0]}-{c[1]}" for c in CASES])
def test_a_service_killed_mid_phase_loses_nothing_finished_and_the_run_completes(tmp_path, phase, service, robot,
                                                                                 cue):
    data, out = tmp_path / "data", tmp_path / "out"
    env = {**os.environ, "MIMIC_REALTIME_FACTOR": "200"}  # about 1 s an episode: the kill lands inside it
    run = Streamed([sys.executable, "-m", "services.cli", "experiment", "--demos", "3", "--runs", str(RUNS),
                    "--policies", "bayes", "--seed", "8", "--data", str(data), "--out", str(out), "--json"], env=env)
    try:
        wait_for(lambda: run.said(cue) or run.process.poll() is not None, 180, f"the {phase} phase")
        assert run.said(cue), "".join(run.err)[-3000:]
        if phase == "recording":
            wait_for(lambda: list(data.rglob("*.incomplete.mcap")), 60, "a demonstration under way")
        time.sleep({"recording": 0.1, "training": 0.3}.get(phase, 0.0))
        victim = wait_for(lambda: child_serving(run.pid, service, robot), 10, f"the {service} of {robot}")
        helpers = descendants(victim)  # e.g. the trainer's fitting pool
        os.kill(victim, signal.SIGKILL)
        killed = time.monotonic()
        wait_for(lambda: not any(map(running, helpers)), 30, f"the processes the {service} started to exit")
        code = run.wait(timeout=300)
        finished = time.monotonic() - killed
    finally:
        run.kill()
    log = "".join(run.err)
    assert code == 0, log[-4000:]
    assert f"{service} exited with code -9; restarting it" in log
    result = json.loads(run.out[-1])
    assert all(len(trials) == RUNS for trials in result["trials"].values())
    assert all(t["outcome"] in ("goal", "collision", "help", "timeout") for ts in result["trials"].values() for t in ts)
    assert json.loads((out / "result.json").read_text())["model_id"] == result["model_id"]
    # nothing finished is lost: every complete file reads back sound, the model and its bundle too
    complete = [r for r in list_recordings(data) if r.complete]
    assert complete and all(r.problem is None for r in complete)
    assert {d["id"] for d in result["demos"]} <= {r.id for r in complete}
    store = ModelStore(data / "models", LocalSecrets.load(data / SECRETS_SUBDIR).signer())
    assert store.get(result["model_id"]) is not None and not store.refused()
    assert ModelBundle.from_bytes(store.bundle(result["model_id"])).lineage.demos
    assert finished < 240

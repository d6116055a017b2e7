"""``mimic experiment`` end to end over real processes: a short run's JSON, Table 1 and files."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

from services.recordings import list_recordings, recording_files
from shared import gait

from ._mcap import recorded_messages

pytestmark = pytest.mark.slow  # mimic experiment and the documented up-record-train-evaluate flow, end to end


def test_short_experiment_prints_table_1_and_writes_its_figures(tmp_path):
    data, out = tmp_path / "data", tmp_path / "out"
    command = [sys.executable, "-m", "services.cli", "experiment", "--demos", "3", "--runs", "1",
               "--policies", "bayes,knn", "--seed", "4", "--data", str(data), "--out", str(out), "--json"]
    done = subprocess.run(command, capture_output=True, text=True, timeout=240)
    assert done.returncode == 0, done.stderr[-3000:]
    result = json.loads(done.stdout)
    assert set(result["table"]) == {"bayes", "knn"}
    for kind, row in result["table"].items():
        assert set(row) == {"success", "collision", "help", "timeout", "distance_success", "distance_failure"}
        assert row["success"] + row["collision"] + row["help"] + row["timeout"] == 1
        distance = row["distance_success"] if row["success"] else row["distance_failure"]
        assert distance == pytest.approx(result["trials"][kind][0]["distance"], abs=1e-3)
    assert len(result["demos"]) == 3 and result["model_demos"] == [d["id"] for d in result["demos"]]
    assert result["training"] == {"demos": result["model_demos"]}  # only the demonstrations: the trainer's preset
    recorded = {r.id: r for r in list_recordings(data)}
    for entry in result["demos"]:  # every recorded move turns the way its command says (no command one step late)
        demo = recorded[entry["id"]].demonstration
        turns = np.array([gait.turn_of(int(c)) for c in demo.C[:-1]])
        assert np.all(np.abs(gait.wrap_angle(np.diff(demo.Z[:, 2])) - turns * np.radians(15)) < np.radians(8))
    assert len(result["starts"]) == 1
    assert result["starts"][0] not in [d["start"] for d in result["demos"]]
    assert result["trials"]["bayes"][0]["start"] == result["trials"]["knn"][0]["start"] == result["starts"][0]
    # every trial is recorded too, one file each, every channel decodable; the Bayesian one with its beliefs
    for kind in ("bayes", "knn"):
        files = recording_files(data, f"hex1-{kind}")
        assert len(files) == 1, files
        trial = recorded_messages(str(files[0]))
        steps = result["trials"][kind][0]["steps"]  # the last pose may be answered before its outcome arrives
        decided = {command.seq for command in trial["ModeCommand"]}  # a command sent again on a watchdog is one
        assert steps <= len(decided) <= steps + 1
        assert len(trial["Belief"]) >= len(decided)
        assert all(b.model_id == result["model_id"] for b in trial["Belief"])
        clouds = [len(b.particles) for b in trial["Belief"]]
        assert (min(clouds) > 100) if kind == "bayes" else (max(clouds) == 0)
    assert {r.kind for r in list_recordings(data, "hex1-bayes")} == {"trial"}
    assert len(result["figures"]) == 2
    assert result["replay_identical"] is True  # Fig. 8's in-process replay took the bus trial's commands
    for figure in result["figures"]:
        assert Path(figure).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert json.loads((out / "result.json").read_text())["model_id"] == result["model_id"]
    assert f"model {result['model_id']} loaded by the policy" in done.stderr

    # a second run reuses the recorded demonstrations instead of recording new ones
    again = subprocess.run([*command[:-1], "--policies", "knn", "--json"], capture_output=True, text=True, timeout=240)
    assert again.returncode == 0, again.stderr[-3000:]
    assert [d["id"] for d in json.loads(again.stdout)["demos"]] == [d["id"] for d in result["demos"]]
    assert "recording" not in again.stderr


def test_the_documented_flow_up_record_train_over_rest_evaluate(tmp_path):
    """README: ``mimic up --teleop``, ``mimic record``, ``curl -X POST /v1/training-jobs -d '{}'`` (with the token
    ``mimic up`` made), ``mimic evaluate --model ID``, all on one data directory and so one set of secrets."""
    from services.clients.trainer import TrainerClient
    from services.security.local import SECRETS_SUBDIR, LocalSecrets

    from ._trainer_fixtures import free_port

    endpoint, port, data = f"tcp/127.0.0.1:{free_port()}", free_port(), str(tmp_path / "data")
    cli = [sys.executable, "-m", "services.cli"]
    up = subprocess.Popen([*cli, "up", "--teleop", "--endpoint", endpoint, "--data", data,
                           "--trainer-port", str(port), "--foxglove-port", str(free_port())], stderr=subprocess.PIPE,
                           text=True)
    try:
        for line in up.stderr:
            if "alive on" in line or up.poll() is not None:
                break
        assert up.poll() is None, "mimic up exited"
        threading.Thread(target=up.stderr.read, daemon=True).start()  # keep the services' logs flowing
        recorded = subprocess.run([*cli, "record", "--demos", "3", "--seed", "20", "--endpoint", endpoint, "--data",
                                   data, "--json"], capture_output=True, text=True, timeout=180)
        assert recorded.returncode == 0, recorded.stderr[-3000:]
        token = LocalSecrets.load(tmp_path / "data" / SECRETS_SUBDIR).trainer_token
        with TrainerClient(f"http://127.0.0.1:{port}") as anyone, pytest.raises(RuntimeError, match="401"):
            anyone.train({})
        with TrainerClient(f"http://127.0.0.1:{port}", token=token) as trainer:
            model_id = trainer.train({})
            record = trainer.model(model_id)
        assert record["preset"] == "hexapod"
        assert sorted(record["demos"]) == sorted(d["id"] for d in json.loads(recorded.stdout)["demos"]
                                                 if d["outcome"] == "goal")
        done = subprocess.run([*cli, "evaluate", "--model", model_id, "--runs", "1", "--endpoint", endpoint,
                               "--trainer", f"http://127.0.0.1:{port}", "--data", data, "--out", str(tmp_path / "out"),
                               "--json"],
                              capture_output=True, text=True, timeout=240)
        assert done.returncode == 0, done.stderr[-3000:]
        result = json.loads(done.stdout)
        assert result["model_id"] == model_id and set(result["table"]) == {"bayes", "knn", "gmm", "bc"}
        assert all(sum(row[k] for k in ("success", "collision", "help", "timeout")) == 1
                   for row in result["table"].values())
        assert result["replay_identical"] is True
        unknown = subprocess.run([*cli, "evaluate", "--model", "no-such-model", "--endpoint", endpoint,
                                  "--trainer", f"http://127.0.0.1:{port}", "--data", data], capture_output=True,
                                 text=True, timeout=60)
        assert unknown.returncode == 1 and "404" in unknown.stderr
    finally:
        up.terminate()
        up.wait(30)

"""``mimic experiment`` end to end over real processes: a short run's JSON, Table 1 and files."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from shared import demos, gait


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
    assert len(result["demos"]) == 3 and all(Path(d["path"]).is_file() for d in result["demos"])
    for entry in result["demos"]:  # every recorded move turns the way its command says (no command one step late)
        demo = demos.read_demo(entry["path"])
        turns = np.array([gait.turn_of(int(c)) for c in demo.C[:-1]])
        assert np.all(np.abs(gait.wrap_angle(np.diff(demo.Z[:, 2])) - turns * np.radians(15)) < np.radians(8))
    assert (data / "models" / f"{result['model_id']}.msgpack").is_file()
    assert len(result["starts"]) == 1
    assert result["starts"][0] not in [d["start"] for d in result["demos"]]
    assert result["trials"]["bayes"][0]["start"] == result["trials"]["knn"][0]["start"] == result["starts"][0]
    assert len(result["figures"]) == 2
    assert result["replay_identical"] is True  # Fig. 8's in-process replay took the bus trial's commands
    for figure in result["figures"]:
        assert Path(figure).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert json.loads((out / "result.json").read_text())["model_id"] == result["model_id"]
    assert "trained and loaded by the policy" in done.stderr

    # a second run reuses the recorded demonstrations instead of recording new ones
    again = subprocess.run([*command[:-1], "--policies", "knn", "--json"], capture_output=True, text=True, timeout=240)
    assert again.returncode == 0, again.stderr[-3000:]
    assert [d["id"] for d in json.loads(again.stdout)["demos"]] == [d["id"] for d in result["demos"]]
    assert "recording" not in again.stderr

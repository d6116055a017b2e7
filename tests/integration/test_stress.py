"""`mimic stress` end to end, and the Bayesian policy under stress closed-loop on several seeds."""

import json
import subprocess
import sys

import pytest

from services.courses import load_course
from services.experiment import stress

pytestmark = pytest.mark.slow  # mimic stress and closed-loop trials without measurements


def test_mimic_stress_prints_its_table_writes_its_files_and_checks_a_condition_over_the_services(tmp_path):
    command = [sys.executable, "-m", "services.cli", "stress", "--conditions", "nominal,occluded", "--runs", "2",
               "--demos", "4", "--policies", "bayes,bc", "--seed", "3", "--bus-check", "occluded", "--json",
               "--out", str(tmp_path)]
    done = subprocess.run(command, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    result = json.loads(done.stdout.strip().splitlines()[-1])
    assert result["course"] == "default" and set(result["conditions"]) == {"nominal", "occluded"}
    for row in result["conditions"].values():
        assert set(row) == {"bayes", "bc"}
        assert all(sum(counts.values()) == 2 and set(counts) == {"success", "collision", "help", "timeout"}
                   for counts in row.values())
    check = result["bus_check"]
    assert check["condition"] == "occluded" and check["identical"] is True
    assert check["over_services"] == check["in_process"] == result["conditions"]["occluded"]
    assert (tmp_path / "stress.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "| occluded |" in (tmp_path / "stress.md").read_text()
    assert json.loads((tmp_path / "result.json").read_text())["conditions"] == result["conditions"]
    bad = subprocess.run([*command[:4], "--conditions", "nominal,fog"], capture_output=True, text=True, timeout=60)
    assert bad.returncode == 1 and "subset of" in bad.stderr


@pytest.mark.parametrize("seed", [11, 12, 13])
def test_the_bayesian_policy_never_collides_without_measurements(seed):
    course, fitted = load_course("default"), {}
    for name in ("occluded", "dropout20"):
        ready = stress.setup(course, name, 5, 10, seed, fitted=fitted)
        outcomes = [t.outcome for t in stress.condition_trials(course, ready, seed, ("bayes",))["bayes"]]
        assert "collision" not in outcomes and outcomes.count("goal") >= 4, (name, outcomes)

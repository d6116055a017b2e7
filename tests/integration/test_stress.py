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
        assert set(row) == {"bayes", "bc", "expert"}  # the scripted expert on the same starts and faults
        assert all(sum(counts.values()) == 2 and set(counts) == {"success", "collision", "help", "timeout"}
                   for counts in row.values())
    check = result["bus_check"]
    assert check["condition"] == "occluded" and check["identical"] is True
    policies_only = {kind: counts for kind, counts in result["conditions"]["occluded"].items() if kind != "expert"}
    assert check["over_services"] == check["in_process"] == policies_only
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


@pytest.mark.slow
@pytest.mark.parametrize("seed", [21, 22, 23])
def test_under_slip_the_bayesian_policy_does_about_as_well_as_the_expert_and_never_collides(seed):
    """Issue #32: under slip ×2.5 on the long course the policy reaches the goal within 1 of 5 of the scripted
    expert driving the same starts through the same slip, and never collides."""
    course = load_course("long")
    ready = stress.setup(course, "slip2.5x", 5, 10, seed)
    bayes = [t.outcome for t in stress.condition_trials(course, ready, seed, ("bayes",))["bayes"]]
    expert = [t.outcome for t in stress.expert_trials(course, ready, seed)]
    assert "collision" not in bayes and bayes.count("goal") >= expert.count("goal") - 1, (bayes, expert)

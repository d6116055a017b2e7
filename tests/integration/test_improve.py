"""`mimic improve` end to end: supervised trials over the services, takeovers recorded and trained on, the policy
swapping models between rounds, lineage in the model records."""

import json
import subprocess
import sys

import pytest

from services.recordings import list_recordings
from shared import demos

pytestmark = pytest.mark.slow  # mimic improve: supervised trials, retraining, model swaps


def test_mimic_improve_records_takeovers_trains_on_them_and_swaps_the_model(tmp_path):
    command = [sys.executable, "-m", "services.cli", "improve", "--course", "default", "--demos", "1", "--rounds",
               "1", "--runs", "3", "--seed", "3", "--json", "--data", str(tmp_path / "data"), "--out",
               str(tmp_path / "out")]
    done = subprocess.run(command, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    result = json.loads(done.stdout.strip().splitlines()[-1])
    first, second = result["rounds"]
    assert result["course"] == "default" and (first["round"], second["round"]) == (0, 1)
    for row in (first, second):
        assert row["trials"] == 3 and row["autonomous_success"] + row["help"] <= 3
        assert {"model_id", "help", "collision", "operator_steps"} <= set(row)
    # one demonstration: the fail-safe's single-demonstration threshold hands over, and the takeovers are taught
    assert first["help"] >= 1 and first["operator_steps"] > 0 and first["parent"] is None
    assert second["parent"] == first["model_id"] != second["model_id"]
    assert second["interventions"] >= 1 and second["recordings"] == 1 + second["interventions"]
    assert second["operator_steps_taught"] > 0

    recordings = list_recordings(tmp_path / "data")
    assert len(recordings) == 1 + 3 + 3 and all(r.complete and r.problem is None for r in recordings)
    kinds = [r.kind for r in recordings]
    assert kinds[0] == demos.DEMONSTRATION and kinds.count(demos.INTERVENTION) >= first["help"]
    for recording in recordings[1:]:
        assert recording.metadata["supervised"] == "true" and recording.model_id
        if recording.kind == demos.INTERVENTION:
            sources = recording.demonstration.sources
            assert set(sources[:recording.takeover_seq]) <= {"policy"} and set(sources[recording.takeover_seq:]) == {"operator"}
            assert recording.unusable_reason is None or recording.outcome != "goal"
    assert (tmp_path / "out" / "learning_curve.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("course, seed", [("long", 5), ("mirrored", 9)])
def test_three_rounds_of_takeovers_make_the_policy_drive_alone_without_collisions(tmp_path, course, seed):
    command = [sys.executable, "-m", "services.cli", "improve", "--course", course, "--demos", "1", "--rounds", "3",
               "--runs", "10", "--seed", str(seed), "--json", "--data", str(tmp_path / "data")]
    done = subprocess.run(command, capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stderr[-3000:]
    rounds = json.loads(done.stdout.strip().splitlines()[-1])["rounds"]
    assert [row["collision"] for row in rounds[1:]] == [0, 0, 0]
    assert rounds[3]["autonomous_success"] >= 9 and rounds[3]["operator_steps"] <= rounds[1]["operator_steps"]

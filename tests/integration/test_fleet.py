"""``mimic fleet`` over real processes: two policy workers share the robots, one joins late, one is killed."""

from __future__ import annotations

import pytest

from services.experiment.fleet import FleetOptions, run_fleet

pytestmark = pytest.mark.slow  # mimic fleet with a worker killed


def test_two_workers_share_the_robots_and_the_survivor_takes_over_a_killed_one():
    result = run_fleet(FleetOptions(robots=4, workers=2, runs=2, compare_workers=True, kill_worker_at=0.8))
    first, second = result["phases"]
    # a worker joining between the phases took its share: each robot has one worker, the two shares split the fleet
    assert first["shares"] == {"worker-1": ["hex1", "hex2", "hex3", "hex4"]}
    assert sorted(second["shares"]["worker-1"] + second["shares"]["worker-2"]) == ["hex1", "hex2", "hex3", "hex4"]
    assert second["shares"]["worker-2"], "worker-2 drives nothing: the kill would test nothing"
    for phase in result["phases"]:  # every episode ended with an outcome, none lost or stuck
        assert phase["episodes"] == 8
        assert phase["success"] + phase["collision"] + phase["help"] + phase["timeout"] == 8
        assert phase["double_answers"] == 0
    assert second["killed"] == "worker-2"
    assert result["reassigned_after_kill_s"] is not None and result["reassigned_after_kill_s"] < 2.0
    assert result["per_worker"]["worker-1"]["decisions_by_robot"].keys() == {"hex1", "hex2", "hex3", "hex4"}
    # the plants ignored no second decision; only, under load, a command its worker sent again after the plant's
    # watchdog when the first one had been late rather than lost
    assert result["ignored_not_current_pose"] <= result["sent_again"]

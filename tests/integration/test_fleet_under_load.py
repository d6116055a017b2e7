"""Failover on an oversubscribed CPU (issue #31): with six busy loops beside the fleet, the robots of a SIGKILLed
policy worker get a command from the survivor within 3 s (on a quiet machine about 0.1 s)."""

from __future__ import annotations

import pytest

from services.experiment.fleet import FleetOptions, run_fleet

pytestmark = pytest.mark.slow  # mimic fleet with a worker killed beside six busy loops


def test_the_survivor_takes_over_a_killed_worker_within_3_s_beside_six_busy_loops():
    # the episodes start a few seconds into the phase on a loaded machine: the kill comes while they run
    result = run_fleet(FleetOptions(robots=8, workers=2, runs=3, kill_worker_at=6.0, busy_loops=6))
    (phase,) = result["phases"]
    assert phase["killed"] == "worker-2" and phase["shares"]["worker-2"], phase["shares"]
    assert phase["episodes"] == 24 and phase["success"] + phase["collision"] + phase["help"] + phase["timeout"] == 24
    assert phase["double_answers"] == 0
    assert result["reassigned_after_kill_s"] is not None, "the killed worker's robots had ended before the kill"
    assert result["reassigned_after_kill_s"] <= 3.0, result["reassigned_by_robot"]

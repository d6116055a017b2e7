"""The policy service as one worker of a fleet: it follows only its rendezvous share of the robots, forgets a robot
that leaves its share and asks the plant for the running episode of one that joins it."""

from __future__ import annotations

import logging

from shared.policy import BayesConfig
from services.policy.service import PolicyService, _route
from services.security.signing import ModelVerifier
from shared import fleet, gait, keys, messages

ROBOTS = [f"hex{i}" for i in range(1, 13)]


def _worker(worker_id: str | None) -> PolicyService:
    return PolicyService("bayes", {}, BayesConfig(), logging.getLogger("test.fleet"),
                         verifier=ModelVerifier(None, allow_unsigned=True), worker_id=worker_id)


def _pose(robot: str, seq: int) -> messages.Pose:
    return messages.Pose(robot=robot, episode="p-1", seq=seq, stamp=1.0, x=0.5, y=0.5, theta=0.0, measured_seq=seq,
                         height="high", mode=gait.HS, source="" if seq == 0 else "policy")


def _followed(service: PolicyService) -> set[str]:
    for robot in ROBOTS:
        service.on_event(messages.Event(robot=robot, episode="p-1", seq=1, stamp=1.0, kind="reset",
                                        detail={"seed": 1, "course": "default"}))
    return set(service.robots)


def test_a_worker_follows_only_its_share_and_the_workers_split_the_fleet():
    one, two = _worker("w1"), _worker("w2")
    for service, other in ((one, "w2"), (two, "w1")):
        service.on_worker(other, alive=True)
    shares = fleet.shares(ROBOTS, ["w1", "w2"])
    assert _followed(one) == set(shares["w1"]) and _followed(two) == set(shares["w2"])
    assert _followed(_worker(None)) == set(ROBOTS)  # without a worker id: every robot, as before


def test_a_dead_workers_robots_join_the_survivor_mid_episode():
    service = _worker("w1")
    service.on_worker("w2", alive=True)
    theirs = fleet.shares(ROBOTS, ["w1", "w2"])["w2"]
    _followed(service)
    service.on_worker("w2", alive=False)
    for robot in theirs:  # their episode's reset went by before: the survivor asks the plant for it
        assert service.on_pose(_pose(robot, 7)) == []
    assert service.lookups == theirs
    assert service.counters["workers_left"] == 1


def test_a_joining_worker_takes_robots_away_and_they_are_forgotten():
    service = _worker("w1")
    _followed(service)
    service.on_worker("w3", alive=True)
    service.on_worker("w3", alive=True)  # a token seen twice (history and live) counts once
    assert set(service.robots) == set(fleet.shares(ROBOTS, ["w1", "w3"])["w1"])
    assert service.counters["robots_handed_over"] == len(fleet.shares(ROBOTS, ["w1", "w3"])["w3"])
    assert service.counters["workers_joined"] == 1
    service.on_worker("w1", alive=False)  # its own token: never leaves its own live set
    assert service.workers == {"w1", "w3"}
    assert service.stats()["workers"] == ["w1", "w3"]


def test_worker_tokens_are_routed_to_the_fleet():
    assert _route(keys.worker_key("w2")) == "worker"

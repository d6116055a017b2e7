"""Rendezvous assignment of robots to policy workers: one owner each, balanced shares, minimal movement."""

import hashlib
from collections import Counter

from shared import fleet

ROBOTS = [f"hex{i}" for i in range(2000)]


def test_every_robot_has_exactly_one_owner_and_all_workers_agree():
    workers = {"w1", "w2", "w3"}
    found = fleet.shares(ROBOTS, workers)
    assert sorted(robot for share in found.values() for robot in share) == sorted(ROBOTS)
    # the order a worker lists the live set in changes nothing
    assert all(fleet.owner(robot, sorted(workers)) == fleet.owner(robot, sorted(workers, reverse=True))
               for robot in ROBOTS[:200])


def test_the_weight_is_stable_across_processes():
    # a fixed value: Python's salted hash() would differ between runs and machines
    digest = hashlib.blake2b(b"w1\x00hex1", digest_size=8).digest()
    assert fleet.weight("w1", "hex1") == int.from_bytes(digest, "big")
    assert fleet.owner("hex1", ["w1", "w2"]) == fleet.owner("hex1", ["w2", "w1"])


def test_shares_are_balanced():
    for n in (2, 3, 5):
        counts = Counter({worker: len(share) for worker, share in
                          fleet.shares(ROBOTS, [f"w{i}" for i in range(n)]).items()})
        expected = len(ROBOTS) / n
        assert all(abs(count - expected) < 0.12 * expected for count in counts.values()), counts


def test_a_leaving_worker_moves_only_its_own_robots():
    before = {robot: fleet.owner(robot, ["w1", "w2", "w3"]) for robot in ROBOTS}
    after = {robot: fleet.owner(robot, ["w1", "w3"]) for robot in ROBOTS}
    moved = {robot for robot in ROBOTS if before[robot] != after[robot]}
    assert moved == {robot for robot in ROBOTS if before[robot] == "w2"}


def test_a_joining_worker_takes_only_robots_it_now_owns():
    before = {robot: fleet.owner(robot, ["w1", "w2"]) for robot in ROBOTS}
    after = {robot: fleet.owner(robot, ["w1", "w2", "w3"]) for robot in ROBOTS}
    moved = [robot for robot in ROBOTS if before[robot] != after[robot]]
    assert all(after[robot] == "w3" for robot in moved)
    assert abs(len(moved) - len(ROBOTS) / 3) < 0.12 * len(ROBOTS) / 3


def test_no_worker_no_owner():
    assert fleet.owner("hex1", []) is None
    assert fleet.shares(["hex1"], []) == {}
    assert fleet.shares([], ["w1"]) == {"w1": []}

"""Which policy worker drives which robot: rendezvous (highest-random-weight) hashing over the live workers.

    from shared import fleet
    fleet.owner("hex3", {"w1", "w2"})            # 'w2': the worker whose weight for hex3 is highest
    fleet.shares(["hex1", "hex2"], {"w1", "w2"})  # {"w1": ["hex2"], "w2": ["hex1"]}

Every worker computes the rule on its own from the set of live workers it sees (their liveliness tokens), so no
coordinator is needed: workers that see the same set agree on every robot. A robot's weights do not depend on
the other workers, so a worker leaving moves only its own robots (each to its runner-up) and a worker joining
takes only the robots it now weighs highest. The weight is a stable hash (BLAKE2b), the same in every process
and on every machine, unlike Python's salted ``hash()``.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterable


def weight(worker: str, robot: str) -> int:
    """The rendezvous weight of ``worker`` for ``robot``: 64 bits of BLAKE2b over both names."""
    digest = hashlib.blake2b(f"{worker}\x00{robot}".encode(), digest_size=8).digest()
    return int.from_bytes(digest, "big")


def owner(robot: str, workers: Iterable[str]) -> str | None:
    """The worker that drives ``robot``: the highest weight (ties, never seen in practice, to the larger name);
    None when there is no worker."""
    return max(workers, key=lambda worker: (weight(worker, robot), worker), default=None)


def shares(robots: Iterable[str], workers: Iterable[str]) -> dict[str, list[str]]:
    """Every worker's robots (sorted; a worker with none gets an empty list)."""
    live = sorted(set(workers))
    out: dict[str, list[str]] = {worker: [] for worker in live}
    for robot in sorted(set(robots)):
        if live:
            out[owner(robot, live)].append(robot)
    return out

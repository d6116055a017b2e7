"""The services' inbox (services/zenoh_util.py): per-subscription payload caps, keys left to another subscription,
and every refusal counted."""

import zenoh

from services.zenoh_util import Inbox


class _Session:
    """What ``Inbox.subscribe`` uses of a zenoh.Session: it keeps each subscription's callback."""

    def __init__(self):
        self.callbacks: dict[str, object] = {}

    def declare_subscriber(self, key, callback):
        self.callbacks[key] = callback
        return key


class _Sample:
    def __init__(self, key: str, size: int):
        self.key_expr = zenoh.KeyExpr(key)
        self.payload = bytes(size)


def _deliver(session: _Session, key: str, size: int) -> None:
    """Hand a sample to every subscription whose key expression matches, as Zenoh does."""
    for pattern, callback in session.callbacks.items():
        if zenoh.KeyExpr(pattern).intersects(zenoh.KeyExpr(key)):
            callback(_Sample(key, size))


def _drain(inbox: Inbox) -> list[tuple[str, str, int]]:
    items = []
    while (item := inbox.get(timeout=0.0)) is not None:
        items.append((item[0], str(item[1].key_expr), len(item[1].payload)))
    return items


def test_models_have_their_own_cap_and_reach_the_inbox_once():
    session, inbox = _Session(), Inbox(max_payload=100, max_bytes=20_000)
    inbox.subscribe(session, "mimic/models/*", "model", max_payload=5_000)
    inbox.subscribe(session, "mimic/*/mocap/pose", "bus")
    _deliver(session, "mimic/models/m1", 4_000)      # far over the message cap, under the model cap
    _deliver(session, "mimic/hex1/mocap/pose", 50)
    assert _drain(inbox) == [("model", "mimic/models/m1", 4_000), ("bus", "mimic/hex1/mocap/pose", 50)]
    _deliver(session, "mimic/models/m2", 6_000)      # over the model cap
    _deliver(session, "mimic/hex1/mocap/pose", 101)  # over the message cap
    assert _drain(inbox) == []
    assert inbox.counters() == {"inbox_dropped": 0, "inbox_oversize": 2,
                                "inbox_oversize_by_tag": {"model": 1, "bus": 1},
                                "inbox_received_by_tag": {"model": 2, "bus": 2}}


def test_a_full_inbox_drops_and_counts():
    session, inbox = _Session(), Inbox(max_payload=100, max_bytes=10_000)
    inbox.subscribe(session, "mimic/models/*", "model", max_payload=5_000)
    for i in range(3):
        _deliver(session, f"mimic/models/m{i}", 4_000)
    assert [key for _, key, _ in _drain(inbox)] == ["mimic/models/m0", "mimic/models/m1"]
    assert inbox.counters()["inbox_dropped"] == 1 and inbox.queued_bytes == 0

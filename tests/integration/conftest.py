"""Fixtures for tests with real processes over loopback Zenoh: a free port per test, a supervised stack of
services on it, and a client session for the test itself."""

from __future__ import annotations

import socket
import time
from collections.abc import Callable
from pathlib import Path

import pytest
import zenoh

from services.launcher import Supervisor, alive_services
from services.zenoh_util import client_config, query_json
from shared import keys, messages

ROBOT = "hex1"


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


@pytest.fixture
def endpoint() -> str:
    """A loopback endpoint no other test uses (never the default 7447)."""
    return f"tcp/127.0.0.1:{free_port()}"


@pytest.fixture
def stack(endpoint, tmp_path):
    """A Supervisor on ``endpoint`` with ``tmp_path`` as data directory, its router already running; every
    child is stopped afterwards."""
    with Supervisor(endpoint, ROBOT, tmp_path) as group:
        group.start(["router"])
        group.wait_alive(timeout=30)
        yield group


@pytest.fixture
def bus(stack):
    """The test's own client session on the stack's router."""
    session = zenoh.open(client_config([stack.endpoint], wait_seconds=30.0))
    yield session
    session.close()


def children_of(pid: int) -> dict[str, int]:
    """service name -> pid of the direct children of ``pid`` (of any of its threads: a supervisor restarts children
    from its monitor thread) that run ``python -m services.<name>``; threads and children that end meanwhile are
    skipped."""
    found = {}
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            children = (task / "children").read_text().split()
        except FileNotFoundError:
            continue
        for child in children:
            try:
                argv = Path(f"/proc/{child}/cmdline").read_bytes().split(b"\0")
            except FileNotFoundError:
                continue
            if b"-m" in argv:
                found[argv[argv.index(b"-m") + 1].decode().removeprefix("services.")] = int(child)
    return found


def wait_for(condition: Callable[[], object], timeout: float, what: str, interval: float = 0.05):
    """Poll ``condition`` until it returns something truthy; fail the test with ``what`` after ``timeout``."""
    deadline = time.monotonic() + timeout
    while True:
        value = condition()
        if value:
            return value
        if time.monotonic() > deadline:
            pytest.fail(f"timed out after {timeout} s waiting for {what}")
        time.sleep(interval)


def stats(session: zenoh.Session, service: str) -> dict:
    """The counters of one service (fails if it does not answer)."""
    replies = query_json(session, keys.stats_key(ROBOT, service))
    assert len(replies) == 1, f"{service} stats: expected one reply, got {replies}"
    return replies[0]


def reset(session: zenoh.Session, course: str = "default", seed: int = 0) -> messages.ResetReply:
    payload = messages.encode(messages.ResetRequest(course=course, seed=seed))
    replies = list(session.get(keys.reset_key(ROBOT), payload=payload, timeout=10.0))
    assert len(replies) == 1 and replies[0].ok is not None, f"reset failed: {replies}"
    return messages.decode(replies[0].ok.payload.to_bytes(), messages.ResetReply)


def alive(session: zenoh.Session) -> set[str]:
    return alive_services(session, ROBOT)


def events(session: zenoh.Session) -> zenoh.Subscriber:
    return session.declare_subscriber(keys.events_key(ROBOT), zenoh.handlers.FifoChannel(4096))


def next_event(subscriber: zenoh.Subscriber, kinds: set[str], timeout: float) -> messages.Event:
    """The next event of one of ``kinds`` (others are skipped)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        sample = subscriber.try_recv()
        if sample is None:
            time.sleep(0.01)
            continue
        event = messages.decode(sample.payload.to_bytes(), messages.Event)
        if event.kind in kinds:
            return event
    pytest.fail(f"no event of kind {sorted(kinds)} within {timeout} s")


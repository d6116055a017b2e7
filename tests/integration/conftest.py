"""Fixtures for tests with real processes over loopback Zenoh: a free port per test, a supervised stack of
services on it, and a client session for the test itself."""

from __future__ import annotations

import subprocess
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest
import zenoh

from services.clients.trainer import TrainerClient
from services.courses import load_course
from services.experiment import offline
from services.experiment.runner import stack_robots
from services.launcher import Supervisor, alive_services, free_port
from services.security.local import SECRETS_SUBDIR, LocalSecrets
from services.zenoh_util import client_config, query_json
from shared import keys, messages

from ._trainer_fixtures import wait_for_port, write_demo

ROBOT = "hex1"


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


def _service_children(pid: int) -> Iterator[tuple[str, int]]:
    """(service name, pid) of the direct children of ``pid`` (of any of its threads: a supervisor restarts children
    from its monitor thread) that run ``python -m services.<name>``; children that end meanwhile are skipped."""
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
                yield argv[argv.index(b"-m") + 1].decode().removeprefix("services."), int(child)


def descendants(pid: int) -> set[int]:
    """Every process below ``pid`` (children of any of its threads, their children, ...), as seen now."""
    found: set[int] = set()
    todo = [pid]
    while todo:
        try:
            tasks = list(Path(f"/proc/{todo.pop()}/task").iterdir())
        except FileNotFoundError:
            continue
        for task in tasks:
            try:
                children = {int(child) for child in (task / "children").read_text().split()}
            except FileNotFoundError:
                continue
            todo += children - found
            found |= children
    return found


def running(pid: int) -> bool:
    """``pid`` is a live process (not a zombie waiting for its parent)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rpartition(")")[2].split()[0] != "Z"
    except (FileNotFoundError, ProcessLookupError):
        return False


def children_of(pid: int) -> dict[str, int]:
    """service name -> pid of the service children of ``pid`` (the last one of each name)."""
    return dict(_service_children(pid))


def child_serving(pid: int, service: str, robot: str) -> int | None:
    """The pid of ``pid``'s child running ``service`` for ``robot`` (its ``MIMIC_ROBOT``), None if there is none."""
    for name, child in _service_children(pid):
        try:
            environ = Path(f"/proc/{child}/environ").read_bytes().split(b"\0")
        except (FileNotFoundError, ProcessLookupError):
            continue
        if name == service and f"MIMIC_ROBOT={robot}".encode() in environ:
            return child
    return None


class Streamed:
    """A command whose stdout and stderr lines are collected as they come, so a test can wait for a line (say, a
    phase starting) and act on the process meanwhile; ``kill()`` at the end of the test in any case."""

    def __init__(self, argv: list[str], env: dict[str, str] | None = None):
        self.process = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
        self.out: list[str] = []
        self.err: list[str] = []
        self._readers = [threading.Thread(target=self.out.extend, args=(self.process.stdout,), daemon=True),
                         threading.Thread(target=self.err.extend, args=(self.process.stderr,), daemon=True)]
        for reader in self._readers:
            reader.start()

    @property
    def pid(self) -> int:
        return self.process.pid

    def said(self, text: str) -> bool:
        return any(text in line for line in self.err)

    def wait(self, timeout: float) -> int:
        """The exit code, once the command ended and all its output was read."""
        code = self.process.wait(timeout=timeout)
        for reader in self._readers:
            reader.join(timeout=10)
        return code

    def kill(self) -> None:
        if self.process.poll() is None:
            self.process.kill()
            self.process.wait()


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

@pytest.fixture
def trained(tmp_path):
    """A router and a trainer (not restarted: the tests do that) on a secured bus, with a model fitted by the
    trainer on three expert demonstrations of the default course written as recordings."""
    data = tmp_path / "data"
    secrets = LocalSecrets.create(data / SECRETS_SUBDIR, robots=stack_robots("hex1"))  # as `mimic up` makes them
    for i, (Z, C) in enumerate(offline.expert_demonstrations(load_course("default"), n=3, seed=0).pairs):
        write_demo(data, np.asarray(Z), np.asarray(C)[:-1], episode=i, course="default", seed=i)
    endpoint, port = f"tcp/127.0.0.1:{free_port()}", free_port()
    with Supervisor(endpoint, "hex1", data, extra_env={"MIMIC_PORT": str(port)}, echo=False,
                    secrets=secrets) as group:
        group.start(["router"])
        group.wait_alive(30)
        group.start(["trainer"])
        group.wait_alive(60)
        wait_for_port(port)
        url = f"http://127.0.0.1:{port}"
        with TrainerClient(url, token=secrets.trainer_token) as trainer:
            model_id = trainer.train({})
        yield group, data, url, model_id

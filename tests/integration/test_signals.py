"""Every command stops on Ctrl-C (SIGINT) and SIGTERM within a few seconds and without a traceback, even while it
waits for a router that is not there; `mimic view` serves its page at once and says when no router answers."""

from __future__ import annotations

import signal
import sys
import time
from pathlib import Path

import httpx
import pytest

from services.launcher import Supervisor

from .conftest import ROBOT, Streamed, descendants, free_port, running, wait_for

pytestmark = pytest.mark.slow  # every command started, signalled and timed to its exit, one process tree per case

#: seconds a command may take to end after the signal (services/zenoh_util.py STOP_GRACE_SECONDS is 3)
STOP_WITHIN = 6.0
SIGTERM_BIT = 1 << (signal.SIGTERM - 1)


def handles_sigterm(pid: int) -> bool:
    """The process has installed its own SIGTERM handler (its start-up is done)."""
    status = Path(f"/proc/{pid}/status").read_text()
    caught = next(line for line in status.splitlines() if line.startswith("SigCgt:"))
    return bool(int(caught.split()[1], 16) & SIGTERM_BIT)


def stop_and_time(command: Streamed, signum: int) -> float:
    """Seconds ``command`` took to end after ``signum`` (sent once its handlers are in); its children ended too."""
    wait_for(lambda: handles_sigterm(command.pid), 60, "the command's signal handlers")
    time.sleep(1.0)  # into its wait (for a router, in a loop, ...)
    children = descendants(command.pid)
    sent = time.monotonic()
    command.process.send_signal(signum)
    try:
        command.wait(STOP_WITHIN + 10)
    except Exception:
        command.kill()
        raise
    took = time.monotonic() - sent
    wait_for(lambda: not any(running(pid) for pid in children), 5, "the command's children to end")
    return took


NO_ROUTER = "tcp/127.0.0.1:{port}"  # a port nothing listens on


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
@pytest.mark.parametrize("argv", [
    ["-m", "services.plant", "--zenoh-connect", NO_ROUTER],    # blocked in zenoh.open
    ["-m", "services.cli", "view", "--endpoint", NO_ROUTER, "--port", "{port2}"],
    ["-m", "services.cli", "sim", "--runs", "1000"],           # busy computing
    ["-m", "services.cli", "up", "--endpoint", "tcp/127.0.0.1:{port}", "--trainer-port", "{port2}",
     "--foxglove-port", "{port3}", "--data", "{data}"],         # starting its services
], ids=["plant-without-router", "view-without-router", "sim", "up-starting"])
def test_a_command_stops_on_a_signal_quickly_and_without_a_traceback(argv, signum, tmp_path):
    ports = {"port": free_port(), "port2": free_port(), "port3": free_port(), "data": tmp_path}
    command = Streamed([sys.executable, *(arg.format(**ports) for arg in argv)])
    try:
        took = stop_and_time(command, signum)
    finally:
        command.kill()
    stderr = "".join(command.err)
    assert took < STOP_WITHIN, f"took {took:.1f} s; stderr:\n{stderr}"
    assert "Traceback" not in stderr, stderr
    assert command.process.returncode != -signal.SIGKILL


def test_view_serves_its_page_at_once_says_no_router_answers_and_joins_it_later(tmp_path):
    endpoint, port = f"tcp/127.0.0.1:{free_port()}", free_port()
    view = Streamed([sys.executable, "-m", "services.cli", "view", "--endpoint", endpoint, "--port", str(port),
                     "--data", str(tmp_path)])

    def stats() -> dict | None:
        try:
            return httpx.get(f"http://127.0.0.1:{port}/stats", timeout=5).json()
        except httpx.HTTPError:
            return None

    try:
        wait_for(stats, 60, "the view's page")
        assert "<title>mimic · live view</title>" in httpx.get(f"http://127.0.0.1:{port}/", timeout=30).text
        wait_for(lambda: stats()["bus"].startswith(f"no router answers on {endpoint}"), 20, "the status to say so")
        wait_for(lambda: view.said(f"cannot reach a router on {endpoint}"), 10, "stderr to say so")
        with Supervisor(endpoint, ROBOT, tmp_path, echo=False) as group:
            group.start(["router"])
            group.wait_alive(30)
            wait_for(lambda: stats()["bus"] == f"live on {endpoint}", 20, "the view to join the bus")
        with httpx.stream("GET", f"http://127.0.0.1:{port}/events", timeout=30) as events:
            first = next(line for line in events.iter_lines() if line.startswith("data: "))
        assert '"bus":' in first  # the page's status line gets it
        took = stop_and_time(view, signal.SIGTERM)
    finally:
        view.kill()
    assert took < STOP_WITHIN and "Traceback" not in "".join(view.err)

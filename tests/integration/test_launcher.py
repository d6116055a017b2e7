"""`mimic up`: children come alive, logs are prefixed, a child that dies is restarted, Ctrl-C stops them all; it
refuses a taken port or data folder before starting anything; a child that keeps dying is given up with its last
output; no child outlives its supervisor, SIGKILL included."""

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import zenoh

import services.launcher
from services.launcher import Supervisor, alive_services
from services.security.local import SECRETS_SUBDIR, LocalSecrets
from services.zenoh_util import client_config

from .conftest import ROBOT, Streamed, children_of, descendants, free_port, running, wait_for

MIMIC = [sys.executable, "-m", "services.cli"]


def gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return Path(f"/proc/{pid}/stat").read_text().split()[2] == "Z"


@pytest.fixture
def up(tmp_path):
    endpoint, foxglove_port = f"tcp/127.0.0.1:{free_port()}", free_port()
    process = subprocess.Popen(
        [sys.executable, "-m", "services.cli", "up", "--teleop", "--endpoint", endpoint, "--data", str(tmp_path),
         "--trainer-port", str(free_port()), "--foxglove-port", str(foxglove_port)],
        stderr=subprocess.PIPE, text=True,
    )
    lines = []
    for line in process.stderr:
        lines.append(line)
        if "alive on" in line or process.poll() is not None:
            break
    # `mimic up` made the data directory's secrets; the test's sessions run as the experiment role
    auth = LocalSecrets.load(tmp_path / SECRETS_SUBDIR).auth("experiment")
    yield process, endpoint, lines, auth, foxglove_port
    if process.poll() is None:
        process.kill()
        process.wait()


@pytest.mark.slow
def test_up_starts_all_and_ctrl_c_stops_them(up):
    process, endpoint, lines, auth, _ = up
    assert "router, plant, logger, trainer, foxglove_bridge, teleop alive on" in lines[-1]
    with pytest.raises(zenoh.ZError):  # the bus of `mimic up` needs credentials
        zenoh.open(client_config([endpoint], wait_seconds=2))
    assert any(line.startswith("[plant] ") for line in lines) and any(line.startswith("[router] ") for line in lines)
    children = children_of(process.pid)
    everyone = {"router", "plant", "logger", "trainer", "foxglove_bridge", "teleop"}
    assert set(children) == everyone
    with zenoh.open(client_config([endpoint], wait_seconds=10, auth=auth)) as session:
        wait_for(lambda: alive_services(session, ROBOT) == everyone, 5, "every token")
    process.send_signal(signal.SIGINT)
    assert process.wait(30) == 0
    rest = process.stderr.read()
    for name in ("teleop", "logger", "plant", "router"):
        assert f"[{name}] " in rest and f"{name} stopped" in rest
    assert "[foxglove_bridge] " in rest and "Foxglove bridge stopped" in rest
    assert "Traceback" not in "".join(lines) + rest
    assert all(gone(pid) for pid in children.values())


@pytest.mark.slow
def test_up_restarts_a_child_that_dies_and_keeps_the_others(up):
    process, endpoint, _, auth, _ = up
    children = children_of(process.pid)
    os.kill(children["plant"], signal.SIGKILL)
    with zenoh.open(client_config([endpoint], wait_seconds=10, auth=auth)) as session:
        wait_for(lambda: (now := children_of(process.pid)).get("plant") not in (None, children["plant"]) and now,
                 10, "a new plant process")
        wait_for(lambda: "plant" in alive_services(session, ROBOT), 15, "the new plant's token")
    assert process.poll() is None
    again = children_of(process.pid)
    assert {name: pid for name, pid in again.items() if name != "plant"} == \
        {name: pid for name, pid in children.items() if name != "plant"}  # nobody else was touched
    process.send_signal(signal.SIGINT)
    assert process.wait(30) == 0
    assert "plant exited with code -9; restarting it in 1 s" in process.stderr.read()
    wait_for(lambda: all(gone(pid) for pid in again.values()), 5, "every child to exit")


def test_up_refuses_a_taken_trainer_port_naming_who_holds_it_and_starts_nothing(tmp_path):
    with socket.socket() as squatter:
        squatter.bind(("127.0.0.1", 0))
        squatter.listen()
        port = squatter.getsockname()[1]
        up = subprocess.run([*MIMIC, "up", "--endpoint", f"tcp/127.0.0.1:{free_port()}", "--data", str(tmp_path),
                             "--trainer-port", str(port), "--foxglove-port", str(free_port())],
                            capture_output=True, text=True, timeout=60)
    assert up.returncode == 1
    assert f"the trainer's port (--trainer-port {port}): 127.0.0.1:{port} is in use by pid {os.getpid()} (" in up.stderr
    assert "nothing started" in up.stderr and "[router]" not in up.stderr and "alive" not in up.stderr


@pytest.mark.slow
def test_a_second_up_on_the_same_data_folder_or_router_refuses_and_the_first_runs_on(up, tmp_path):
    process, endpoint, _, auth, _ = up
    same_data = subprocess.run([*MIMIC, "up", "--endpoint", f"tcp/127.0.0.1:{free_port()}", "--data", str(tmp_path),
                                "--trainer-port", str(free_port()), "--foxglove-port", str(free_port())],
                               capture_output=True, text=True, timeout=60)
    assert same_data.returncode == 1
    assert f"the data folder {tmp_path} is in use by another `mimic up` (pid {process.pid}, router {endpoint}" \
        in same_data.stderr
    same_router = subprocess.run([*MIMIC, "up", "--endpoint", endpoint, "--data", str(tmp_path / "other"),
                                  "--trainer-port", str(free_port()), "--foxglove-port", str(free_port())],
                                 capture_output=True, text=True, timeout=60)
    assert same_router.returncode == 1
    assert f"the router's port (--endpoint {endpoint})" in same_router.stderr
    assert "services.router" in same_router.stderr and f"started by pid {process.pid}" in same_router.stderr
    assert "[plant]" not in same_router.stderr and "alive" not in same_router.stderr
    assert process.poll() is None
    with zenoh.open(client_config([endpoint], wait_seconds=10, auth=auth)) as session:
        assert alive_services(session, ROBOT) == {"router", "plant", "logger", "trainer", "foxglove_bridge", "teleop"}


def assert_all_gone_soon(pids: set[int], seconds: float = 5.0) -> None:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline and any(running(pid) for pid in pids):
        time.sleep(0.1)
    left = {pid: Path(f"/proc/{pid}/cmdline").read_bytes() for pid in pids if running(pid)}
    assert not left, f"still running {seconds:.0f} s after their supervisor's SIGKILL: {left}"


@pytest.mark.slow
def test_no_child_of_up_outlives_its_sigkill(up):
    process, *_ = up
    everyone = descendants(process.pid)  # the services, and the trainer's own helper process
    assert set(children_of(process.pid)) == {"router", "plant", "logger", "trainer", "foxglove_bridge", "teleop"}
    assert len(everyone) > 5
    process.kill()
    process.wait()
    assert_all_gone_soon(everyone)


def test_no_child_of_record_outlives_its_sigkill(tmp_path):
    record = Streamed([*MIMIC, "record", "--demos", "50", "--endpoint", f"tcp/127.0.0.1:{free_port()}",
                       "--data", str(tmp_path)])
    try:
        wait_for(lambda: set(children_of(record.pid)) == {"router", "plant", "logger", "teleop"}, 60,
                 "record to start its services")
        everyone = descendants(record.pid)
        os.kill(record.pid, signal.SIGKILL)
        record.wait(10)
        assert_all_gone_soon(everyone)
    finally:
        record.kill()


def test_children_started_from_a_short_lived_thread_live_on_and_stop_cleanly(endpoint, tmp_path):
    """The parent-death signal follows the thread that forked a child: no child may die when the thread that
    asked for it (or the restart monitor, which ends first in ``stop``) ends."""
    with Supervisor(endpoint, ROBOT, tmp_path, echo=False, restart=True) as group:
        asking = threading.Thread(target=group.start, args=(["router"],))
        asking.start()
        asking.join()
        group.wait_alive(30)
        first = group.children["router"]
        first.kill()
        wait_for(lambda: group.children["router"] is not first, 10, "the monitor to restart the router")
        group.wait_alive(30)
        restarted = group.children["router"]
        group.stop()
        assert restarted.returncode == 0 and "router stopped" in group.last_output("router")[-1]



def test_a_child_stopped_while_it_still_imports_ends_without_a_traceback(endpoint, tmp_path):
    """Stopping sends SIGTERM: a service stopped before its signal handlers are in (the trainer takes seconds to
    import) ends quietly, where SIGINT raised ``KeyboardInterrupt`` in the middle of an import."""
    with Supervisor(endpoint, ROBOT, tmp_path, echo=False) as group:
        group.start(["trainer"])
        child = group.children["trainer"]
        time.sleep(0.5)  # python has started and is importing
        group.stop()
        assert child.returncode in (0, -signal.SIGTERM)
        assert not any("Traceback" in line or "KeyboardInterrupt" in line for line in group.last_output("trainer"))

def test_a_child_that_keeps_dying_is_given_up_with_its_last_output(endpoint, tmp_path, monkeypatch):
    monkeypatch.setattr(services.launcher, "START_LIMIT_BURST", 3)
    with Supervisor(endpoint, ROBOT, tmp_path, echo=False, restart=True) as group:
        group.start(["no_such_service"])
        assert group.watch(threading.Event()) == 1  # returns by itself, after 1 + 2 s of back-off
        name, code, lines = group.failed
        assert (name, code, group.restarts[name]) == ("no_such_service", 1, 2)
        assert "No module named services.no_such_service" in lines[-1]


def test_start_up_reports_a_child_that_exits_with_its_last_output(endpoint, tmp_path):
    with Supervisor(endpoint, ROBOT, tmp_path, echo=False, restart=True) as group:
        group.start(["router", "no_such_service"])
        with pytest.raises(RuntimeError, match=r"no_such_service exited during start-up \(code 1\); its last output:"
                                               r"(.|\n)*No module named services.no_such_service"):
            group.wait_alive(30)


def test_alive_waits_for_the_health_url_too(endpoint, tmp_path):
    with Supervisor(endpoint, ROBOT, tmp_path, echo=False) as group:
        group.start(["router"])
        group.wait_alive(30)  # its token is there
        with pytest.raises(RuntimeError, match="router not alive after 3 s"):
            group.wait_alive(3, health_urls={"router": f"http://127.0.0.1:{free_port()}/healthz"})


@pytest.mark.slow
def test_up_names_a_service_that_dies_at_start_with_its_last_output_and_stops_the_rest(tmp_path):
    env = dict(os.environ, MIMIC_POSE_RATE_HZ="-1")  # the plant refuses its settings and exits
    up = Streamed([*MIMIC, "up", "--endpoint", f"tcp/127.0.0.1:{free_port()}", "--data", str(tmp_path),
                   "--trainer-port", str(free_port()), "--foxglove-port", str(free_port())], env=env)
    try:
        assert up.wait(90) == 1
    finally:
        up.kill()
    stderr = "".join(up.err)
    assert "mimic up: plant exited during start-up (code 1); its last output:" in stderr
    assert "Input should be greater than 0" in stderr and "mimic up: stopping everything" in stderr
    assert "alive on" not in stderr

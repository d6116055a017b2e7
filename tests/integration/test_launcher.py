"""`mimic up`: children come alive, logs are prefixed, a child that dies is restarted, Ctrl-C stops them all."""

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import zenoh

from services.launcher import alive_services
from services.security.local import SECRETS_SUBDIR, LocalSecrets
from services.zenoh_util import client_config

from .conftest import ROBOT, children_of, free_port, wait_for


def gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return Path(f"/proc/{pid}/stat").read_text().split()[2] == "Z"


@pytest.fixture
def up(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    process = subprocess.Popen(
        [sys.executable, "-m", "services.cli", "up", "--teleop", "--endpoint", endpoint, "--data", str(tmp_path),
         "--trainer-port", str(free_port())],
        stderr=subprocess.PIPE, text=True,
    )
    lines = []
    for line in process.stderr:
        lines.append(line)
        if "alive on" in line or process.poll() is not None:
            break
    # `mimic up` made the data directory's secrets; the test's sessions run as the experiment role
    auth = LocalSecrets.load(tmp_path / SECRETS_SUBDIR).auth("experiment")
    yield process, endpoint, lines, auth
    if process.poll() is None:
        process.kill()
        process.wait()


def test_up_starts_all_and_ctrl_c_stops_them(up):
    process, endpoint, lines, auth = up
    assert "router, plant, logger, trainer, teleop alive on" in lines[-1]
    with pytest.raises(zenoh.ZError):  # the bus of `mimic up` needs credentials
        zenoh.open(client_config([endpoint], wait_seconds=2))
    assert any(line.startswith("[plant] ") for line in lines) and any(line.startswith("[router] ") for line in lines)
    children = children_of(process.pid)
    everyone = {"router", "plant", "logger", "trainer", "teleop"}
    assert set(children) == everyone
    with zenoh.open(client_config([endpoint], wait_seconds=10, auth=auth)) as session:
        wait_for(lambda: alive_services(session, ROBOT) == everyone, 5, "every token")
    process.send_signal(signal.SIGINT)
    assert process.wait(30) == 0
    rest = process.stderr.read()
    for name in ("teleop", "logger", "plant", "router"):
        assert f"[{name}] " in rest and f"{name} stopped" in rest
    assert all(gone(pid) for pid in children.values())


def test_up_restarts_a_child_that_dies_and_keeps_the_others(up):
    process, endpoint, _, auth = up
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

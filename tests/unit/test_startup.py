"""Start-up checks of `mimic up` that need no services: a taken port is named with its holder, one `mimic up` per
data folder (its lock also tells `mimic evaluate` the trainer), and plain help text."""

from __future__ import annotations

import os
import socket

import pytest

from services import cli
from services.launcher.instance import LOCK_NAME, DataFolderInUse, UpLock, running_trainer_url, running_up
from services.launcher.ports import endpoint_address, port_problem


def test_endpoint_address_reads_host_and_port():
    assert endpoint_address("tcp/127.0.0.1:7447") == ("127.0.0.1", 7447)
    assert endpoint_address("tls/[::1]:7448?iface=lo") == ("::1", 7448)
    with pytest.raises(ValueError):
        endpoint_address("tcp/localhost")


def test_a_listening_port_is_named_with_the_process_holding_it():
    with socket.socket() as listener:
        listener.bind(("127.0.0.1", 0))
        listener.listen()
        port = listener.getsockname()[1]
        problem = port_problem("127.0.0.1", port)
        assert problem is not None and f"127.0.0.1:{port} is in use by pid {os.getpid()} (" in problem
    assert port_problem("127.0.0.1", port) is None  # closed: free again


def test_a_port_held_on_every_address_counts_as_taken_on_loopback():
    with socket.socket() as listener:
        listener.bind(("0.0.0.0", 0))
        listener.listen()
        assert f"pid {os.getpid()}" in port_problem("127.0.0.1", listener.getsockname()[1])


def test_one_up_per_data_folder_and_its_trainer_is_found_while_it_runs(tmp_path, monkeypatch):
    monkeypatch.setenv("MIMIC_PORT", "8123")
    assert running_up(tmp_path) is None and running_trainer_url(tmp_path) == "http://127.0.0.1:8123"
    state = {"endpoint": "tcp/127.0.0.1:17447", "trainer_url": "http://127.0.0.1:18000"}
    with UpLock(tmp_path, state):
        assert running_up(tmp_path) == {"pid": os.getpid(), **state}
        assert running_trainer_url(tmp_path) == "http://127.0.0.1:18000"
        with pytest.raises(DataFolderInUse, match=rf"in use by another `mimic up` \(pid {os.getpid()}, router "
                                                 r"tcp/127.0.0.1:17447"):
            UpLock(tmp_path, {}).__enter__()
    assert (tmp_path / LOCK_NAME).exists()  # left behind, but nobody holds it: no `mimic up` runs
    assert running_up(tmp_path) is None and running_trainer_url(tmp_path) == "http://127.0.0.1:8123"
    with UpLock(tmp_path, {"trainer_url": "http://127.0.0.1:18001"}):  # the next start takes it over
        assert running_trainer_url(tmp_path) == "http://127.0.0.1:18001"


def test_evaluate_takes_its_trainer_from_the_running_up_unless_told(tmp_path, monkeypatch):
    from services.experiment import runner

    asked = []

    def evaluation(options):
        asked.append(options.trainer_url)
        raise RuntimeError("stop here")

    monkeypatch.setattr(runner, "run_evaluation", evaluation)
    parser = cli.build_parser(["evaluate"])
    evaluate = parser.parse_args(["evaluate", "--model", "m1", "--data", str(tmp_path)])
    told = parser.parse_args(["evaluate", "--model", "m1", "--data", str(tmp_path), "--trainer", "http://h:1"])
    with UpLock(tmp_path, {"trainer_url": "http://127.0.0.1:18002"}):
        assert evaluate._run(evaluate) == 1 and told._run(told) == 1
    assert asked == ["http://127.0.0.1:18002", "http://h:1"]


def test_help_is_plain_text():
    text = cli.build_parser([]).format_help()
    assert "``" not in text
    assert "mimic: imitation by Bayesian filtering" in text

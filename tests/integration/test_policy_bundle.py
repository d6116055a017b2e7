"""The policy process needs nothing but the bus: started in an empty working directory with no data directory, it
receives a model bundle over Zenoh (larger than any message may be) and drives a plant with each policy kind, the
same commands as the bundle's policies in-process; every payload it refuses shows in its stats."""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys

import pytest

from services.clients.bus import run_episode, serve_bundle
from services.courses import load_course
from services.experiment import offline
from services.launcher import Supervisor, alive_services, interrupt
from services.security.signing import MAX_SIGNED_BYTES
from shared import keys, messages
from shared.messages import MAX_MESSAGE_BYTES

from .conftest import ROBOT, alive, stats, wait_for

pytestmark = pytest.mark.slow  # a fitted bundle driven by every policy kind over the bus

#: the robot each policy kind drives, one plant each
ROBOTS = {"bayes": "hexb", "knn": "hexk", "gmm": "hexg", "bc": "hexc"}
SEED = 11


def _announce(model_id: str, blob: bytes) -> bytes:
    return messages.encode(messages.ModelAnnouncement(model_id=model_id, created=1.0, schema="test", size=len(blob)))


@contextlib.contextmanager
def _policy_in(workdir, endpoint: str, log_path):
    """``python -m services.policy`` started in ``workdir`` with no data directory set, driving ``ROBOTS``."""
    env = {key: value for key, value in os.environ.items() if not key.startswith("MIMIC_")}
    # the stack is an open bus (signed models on a secured one: test_security.py)
    env.update(MIMIC_ZENOH_CONNECT=endpoint, MIMIC_ROBOT=ROBOT, MIMIC_POLICY="off", PYTHONUNBUFFERED="1",
               MIMIC_INSECURE_UNSIGNED_MODELS="1",
               MIMIC_POLICY_MAP=",".join(f"{robot}={kind}" for kind, robot in ROBOTS.items()))
    with open(log_path, "w") as log:
        child = subprocess.Popen([sys.executable, "-m", "services.policy"], cwd=workdir, env=env, stdout=log,
                                 stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, start_new_session=True)
        try:
            yield child
        finally:
            interrupt([child], 10)


def test_a_policy_with_nothing_but_the_bus_drives_every_kind_from_a_bundle(stack, bus, tmp_path_factory):
    course = load_course("default")
    demos = offline.expert_demonstrations(course, n=12, seed=0)
    policies = offline.train(demos.pairs)
    blob = policies.bundle.to_bytes()
    assert len(blob) > MAX_MESSAGE_BYTES  # only a subscription with the bundle's cap can take it

    workdir = tmp_path_factory.mktemp("policy-cwd")
    log_path = tmp_path_factory.mktemp("policy-log") / "policy.log"
    with contextlib.ExitStack() as plants:
        for robot in ROBOTS.values():
            plants.enter_context(Supervisor(stack.endpoint, robot, stack.data_dir)).start(["plant"])
        policy = plants.enter_context(_policy_in(workdir, stack.endpoint, log_path))
        wait_for(lambda: "policy" in alive(bus) or policy.poll() is not None, 60, "the policy to come up")
        assert policy.poll() is None, log_path.read_text()
        for robot in ROBOTS.values():
            wait_for(lambda robot=robot: "plant" in alive_services(bus, robot), 60, f"the plant of {robot}")

        plants.enter_context(serve_bundle(bus, "m-bundle", blob))
        wait_for(lambda: stats(bus, "policy")["model_id"] == "m-bundle", 30, "the policy to load the bundle")

        start = offline.trial_starts(course, 1, seed=0, avoid=demos.starts)[0]
        for kind, robot in ROBOTS.items():
            episode = run_episode(bus, robot, "default", start=start, seed=SEED, timeout=90.0)
            steps = int(episode.outcome.detail["steps"])
            assert steps >= 1 and all(command.source == "policy" for command in episode.commands), kind
            # the same trial in-process from the bundle this test published: identical commands
            replay = offline.run_trials(lambda kind=kind: policies.make(kind), course, [start], seeds=[SEED])[0]
            assert replay.modes == [command.mode for command in episode.commands[:steps]], kind
            assert replay.outcome == episode.outcome.kind, kind

        # refusals: a bundle over the cap, a corrupt one, a message over the message cap on another key
        oversize = bytes(MAX_SIGNED_BYTES + 1)
        bus.put(keys.model_key("m-huge"), oversize, attachment=_announce("m-huge", oversize))
        junk = b"\x82\xa6schema\xa4evil\xa7version\x01"
        bus.put(keys.model_key("m-junk"), junk, attachment=_announce("m-junk", junk))
        bus.put(keys.pose_key(ROBOTS["bayes"]), bytes(MAX_MESSAGE_BYTES + 1))
        report = wait_for(lambda: (s := stats(bus, "policy"))["rejected_total"] >= 3 and s, 30, "three refusals")
        assert report["inbox_oversize_by_tag"] == {"model": 1, "bus": 1}
        assert report["counters"]["models_rejected"] == 1 and report["rejected_total"] == 3
        assert report["model_id"] == "m-bundle" and report["counters"]["models_loaded"] == 1
        assert policy.poll() is None, log_path.read_text()
    assert list(workdir.iterdir()) == []  # it read and wrote no file


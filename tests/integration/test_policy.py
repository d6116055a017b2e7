"""The policy process with a real router and trainer: a model trained before the policy starts still reaches it,
a newer model is swapped in, malformed blobs are refused (the current model kept), and the KNN baseline comes in
the model's bundle."""

from __future__ import annotations

import numpy as np
import pytest

from services.clients.bus import run_episode, serve_bundle
from services.clients.trainer import TrainerClient
from shared import keys, messages

from ._trainer_fixtures import free_port, synthetic_demo, write_demo
from .conftest import ROBOT, stats, wait_for


def _policy_stats(bus) -> dict:
    return stats(bus, "policy")


@pytest.mark.slow
def test_policy_gets_models_over_zenoh_and_refuses_bad_ones(stack, bus, tmp_path):
    rng = np.random.default_rng(0)
    demo_ids = [write_demo(tmp_path, *synthetic_demo(rng), episode=i) for i in range(3)]
    port = free_port()
    stack.start(["trainer"], args={"trainer": ["--port", str(port)]})
    trainer = TrainerClient(f"http://127.0.0.1:{port}")
    trainer.wait_healthy()
    first = trainer.train({"demos": demo_ids[:2]})

    # started after training: the latest-model query at start-up brings the bundle, KNN included
    stack.start(["policy"], args={"policy": ["--policy", "off", "--policy-map", f"{ROBOT}=knn"]})
    stack.wait_alive(timeout=60)
    wait_for(lambda: _policy_stats(bus)["model_id"] == first, 30, f"the policy to load {first}")
    assert _policy_stats(bus)["counters"]["models_loaded"] == 1

    second = trainer.train({"demos": demo_ids})
    wait_for(lambda: _policy_stats(bus)["model_id"] == second, 30, f"the policy to swap in {second}")

    junk = b"\x82\xa6schema\xa4evil\xa7version\x01"
    announcement = messages.encode(messages.ModelAnnouncement(model_id="junk", created=1.0, schema="x", size=len(junk)))
    bus.put(keys.model_key("junk"), junk, attachment=announcement)
    bus.put(keys.model_key("bare"), b"\x00" * 10)  # no announcement at all
    counters = wait_for(lambda: (c := _policy_stats(bus)["counters"]).get("models_rejected", 0) >= 2 and c, 15,
                        "two rejected models")
    assert counters["models_rejected"] == 2 and counters["models_loaded"] == 2
    assert _policy_stats(bus)["model_id"] == second
    assert _policy_stats(bus)["rejected_total"] == 2
    trainer.close()


@pytest.mark.slow
def test_policy_drives_a_plant_and_publishes_its_belief(stack, bus, tmp_path):
    """A Bayesian policy on a model bundle the test serves itself drives the plant's episode to its end: one
    belief per command, all from the policy."""
    from services.courses import load_course
    from services.experiment import offline

    course = load_course("default")
    policies = offline.train(offline.expert_demonstrations(course, n=3, seed=0).pairs)
    stack.start(["plant", "policy"])
    stack.wait_alive(timeout=60)
    with serve_bundle(bus, "m-test", policies.bundle.to_bytes()):
        wait_for(lambda: _policy_stats(bus)["model_id"] == "m-test", 30, "the policy to load the test's model")
    start = offline.trial_starts(course, 1, seed=0)[0]
    episode = run_episode(bus, ROBOT, "default", start=start, seed=11, timeout=60.0)
    end, commands, beliefs = episode.outcome, episode.commands, episode.beliefs
    steps = end.detail["steps"]
    # one command per step, plus at most the answer to the final pose (sent before the outcome arrived)
    assert steps >= 1 and len(commands) in (steps, steps + 1)
    assert all(c.source == "policy" for c in commands)
    assert [(b.seq, b.pose_seq) for b in beliefs] == [(c.seq, c.pose_seq) for c in commands]
    assert [c.pose_seq for c in commands[:steps]] == list(range(steps))
    # the same episode in-process: identical commands (the filter is seeded with the episode's seed; the step
    # guard runs on the map the policy asked the plant for, as run_trials gives it the course)
    replay = offline.run_trials(lambda: policies.make("bayes"), course, [start], seeds=[11])[0]
    assert replay.modes == [c.mode for c in commands[:steps]] and replay.outcome == end.kind
    counters = _policy_stats(bus)["counters"]
    assert counters["course_maps_loaded"] == 1 and "course_maps_missing" not in counters


def test_policy_receives_only_poses_and_events(stack, bus):
    """A worker subscribes to what it answers: the beliefs and commands of the robots (in a fleet, mostly other
    workers') never reach its inbox."""
    stack.start(["policy"])
    stack.wait_alive(timeout=60)
    before = _policy_stats(bus)
    for _ in range(100):
        bus.put(keys.belief_key(ROBOT), b"\x00" * 64)
        bus.put(keys.cmd_key(ROBOT), b"\x00" * 16)
    bus.put(keys.events_key(ROBOT), b"not an event")  # comes after them, and is counted as rejected
    after = wait_for(lambda: (s := _policy_stats(bus))["rejected_total"] > before["rejected_total"] and s, 15,
                     "the policy to reject the malformed event")
    received = after["inbox_received_by_tag"].get("bus", 0) - before["inbox_received_by_tag"].get("bus", 0)
    assert received == 1

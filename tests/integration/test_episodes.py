"""The episode protocol across real processes: a plant killed and restarted under the same robot id is driven at
once, hostile poses change nothing for later episodes, and a policy hot-swaps to a large model between episodes."""

from __future__ import annotations

import time

import pytest

from services.clients.bus import reset, run_episode, serve_bundle
from services.courses import load_course
from services.experiment import offline
from services.launcher import Supervisor, alive_services
from services.zenoh_util import query_json
from shared import keys, messages
from shared.messages import MAX_MESSAGE_BYTES

from ._trainer_fixtures import free_port, write_demo
from .conftest import ROBOT, stats, wait_for

pytestmark = pytest.mark.slow  # closed-loop episodes on real plants and a policy, plants killed and restarted

#: the robot the policy drives, beside the teleop's ROBOT
IMITATOR = "hex2"
CYCLES = 5


@pytest.fixture(scope="module")
def bundle_blob() -> bytes:
    demos = offline.expert_demonstrations(load_course("default"), n=3, seed=0)
    return offline.train(demos.pairs).bundle.to_bytes()


def _policy_robot(bus) -> dict:
    return stats(bus, "policy")["robots"].get(IMITATOR, {})


def _plant_stats(bus, robot: str) -> dict | None:
    replies = query_json(bus, keys.stats_key(robot, "plant"), timeout=1.0)
    return replies[0] if replies else None


def _mid_episode(bus, robot: str, seed: int) -> str:
    """Reset ``robot`` and return its episode id once a few steps were driven."""
    reply = reset(bus, robot, "default", seed=seed)
    wait_for(lambda: (s := _plant_stats(bus, robot)) and s["pose_seq"] is not None and s["pose_seq"] >= 3, 20,
             f"{robot} to take 3 steps")
    return reply.pose.episode


def test_a_plant_killed_mid_episode_and_restarted_is_driven_at_once(stack, bus, bundle_blob):
    slow = {"plant": ["--realtime-factor", "100", "--watchdog-seconds", "30"]}
    stack.start(["plant", "teleop", "policy"], args={**slow, "policy": ["--policy", "off", "--policy-map",
                                                                         f"{IMITATOR}=bayes"]})
    with Supervisor(stack.endpoint, IMITATOR, stack.data_dir) as imitator:
        imitator.start(["plant"], args=slow)
        stack.wait_alive(timeout=60)
        imitator.wait_alive(timeout=60)
        with serve_bundle(bus, "m-small", bundle_blob):
            wait_for(lambda: stats(bus, "policy")["model_id"] == "m-small", 30, "the policy to load the model")

        for cycle in range(CYCLES):
            killed = {robot: _mid_episode(bus, robot, seed=cycle) for robot in (ROBOT, IMITATOR)}
            for group in (stack, imitator):
                group.children["plant"].kill()
                group.children["plant"].wait(5)
                group.start(["plant"], args=slow)
            for robot, group in ((ROBOT, stack), (IMITATOR, imitator)):
                wait_for(lambda robot=robot: "plant" in alive_services(bus, robot), 30, f"{robot}'s new plant")
                # driven at once by whoever drives it: teleop on ROBOT, the policy on IMITATOR
                episode = run_episode(bus, robot, "default", seed=100 + cycle, timeout=60.0)
                assert episode.episode != killed[robot] and not episode.episode.startswith(killed[robot].split("-")[0])
                steps = int(episode.outcome.detail["steps"])
                assert steps >= 10, (cycle, robot, episode.outcome)
                assert {c.source for c in episode.commands} == {"operator" if robot == ROBOT else "policy"}
                assert {c.episode for c in episode.commands} == {episode.episode}
        assert _policy_robot(bus)["model_id"] == "m-small"
        assert stats(bus, "policy")["counters"]["episodes"] == 2 * CYCLES


def test_a_pose_with_an_absurd_seq_or_a_stale_episode_changes_nothing_later(stack, bus, bundle_blob):
    stack.start(["plant", "teleop", "policy"], args={"policy": ["--policy", "off", "--policy-map",
                                                                f"{IMITATOR}=bayes"]})
    with Supervisor(stack.endpoint, IMITATOR, stack.data_dir) as imitator:
        imitator.start(["plant"])
        stack.wait_alive(timeout=60)
        imitator.wait_alive(timeout=60)
        with serve_bundle(bus, "m-small", bundle_blob):
            wait_for(lambda: stats(bus, "policy")["model_id"] == "m-small", 30, "the policy to load the model")
        baseline = {robot: run_episode(bus, robot, "default", seed=7).outcome for robot in (ROBOT, IMITATOR)}
        for robot in (ROBOT, IMITATOR):
            last = reset(bus, robot, "default", seed=8).pose
            hostile = [
                messages.Pose(robot=robot, episode=last.episode, seq=2**63 - 1, stamp=time.time(), x=0.5, y=0.5,
                              theta=0.0, measured_seq=2**63 - 1, height="high", mode=1, source="operator"),
                messages.Pose(robot=robot, episode="0000dead-1", seq=2**63 - 1, stamp=time.time(), x=0.5, y=0.5,
                              theta=0.0, measured_seq=0, height="high", mode=1, source="operator"),
                messages.Pose(robot=robot, episode="0000dead-2", seq=0, stamp=time.time(), x=0.5, y=0.5, theta=0.0,
                              measured_seq=0, height="high", mode=1, source=""),
            ]
            for pose in hostile:
                bus.put(keys.pose_key(robot), messages.encode(pose))
        time.sleep(1.0)
        for robot in (ROBOT, IMITATOR):  # the same seeds as before: the same episodes, whole
            again = run_episode(bus, robot, "default", seed=7).outcome
            assert again.kind == baseline[robot].kind and again.detail["steps"] == baseline[robot].detail["steps"]
        counters = stats(bus, "plant")["counters"]
        assert counters.get("ignored_not_current_pose", 0) >= 1  # the answer to the absurd pose was not executed


def test_a_running_policy_hot_swaps_to_a_model_of_100_demonstrations_between_episodes(stack, bus, tmp_path):
    from services.clients.trainer import TrainerClient
    from services.plant.sim import HexapodSim, rollout
    from shared.operator import ExpertOperator

    course = load_course("default")
    sim, expert = HexapodSim(course), ExpertOperator(course)
    for i in range(100):  # expert demonstrations written as the logger writes them, for the trainer
        expert.reset(seed=1000 + i)
        run = rollout(sim, expert.act, seed=1000 + i, feedback="measured")
        write_demo(stack.data_dir, run.measured_poses, run.modes, outcome=run.outcome, episode=i)
    port = free_port()
    stack.start(["trainer", "policy"], args={"trainer": ["--port", str(port)],
                                            "policy": ["--policy", "off", "--policy-map", f"{IMITATOR}=bayes"]})
    with Supervisor(stack.endpoint, IMITATOR, stack.data_dir) as imitator, \
            TrainerClient(f"http://127.0.0.1:{port}") as trainer:
        imitator.start(["plant"], args={"plant": ["--realtime-factor", "20", "--watchdog-seconds", "30"]})
        stack.wait_alive(timeout=60)
        imitator.wait_alive(timeout=60)
        trainer.wait_healthy()
        usable = [d["id"] for d in trainer.demos() if d["usable"]]
        assert len(usable) >= 95
        small = trainer.train({"demos": usable[:3]})
        wait_for(lambda: stats(bus, "policy")["model_id"] == small, 30, "the policy to load the small model")

        reset(bus, IMITATOR, "default", seed=3)  # an episode in progress while the big model is trained and sent
        big = trainer.train({"demos": usable[:100]}, timeout=300.0)
        assert trainer.model(big)["blob_bytes"] > 4 * MAX_MESSAGE_BYTES
        wait_for(lambda: stats(bus, "policy")["model_id"] == big, 60, "the policy to load the big model")
        assert _policy_robot(bus)["model_id"] == small  # the running episode keeps the model it started with
        episode = run_episode(bus, IMITATOR, "default", seed=4, timeout=120.0)
        assert int(episode.outcome.detail["steps"]) >= 10 and {c.source for c in episode.commands} == {"policy"}
        assert _policy_robot(bus)["model_id"] == big
        report = stats(bus, "policy")
        assert report["counters"]["models_loaded"] == 2 and report["rejected"] == {}  # what was rejected, on failure
        assert report["inbox_oversize"] == 0 and report["inbox_dropped"] == 0

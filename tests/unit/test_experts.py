"""The shipped Gymnasium experts (services/plant/experts) reach their measured success on a few seeds, and the
outcome rule of an ended episode."""

from __future__ import annotations

import numpy as np
import pytest

from services.plant import experts

gymnasium = pytest.importorskip("gymnasium")

#: task -> the least successes on seeds 0-9 (bench/RESULTS.md "bench.experts": on seeds 0-49 CartPole 50, Acrobot 44,
#: MountainCar 29, LunarLander 46 of 50)
LEAST_SUCCESSES = {"CartPole-v1": 10, "Acrobot-v1": 8, "MountainCar-v0": 7, "LunarLander-v3": 9}


@pytest.mark.parametrize("task", sorted(experts.TASKS))
def test_each_expert_succeeds_on_its_seeds(task):
    expert = experts.load(experts.TASKS[task])
    runs = [experts.run_expert(task, expert, seed) for seed in range(10)]
    assert sum(run.outcome == "success" for run in runs) >= LEAST_SUCCESSES[task]


def test_every_task_is_a_discrete_action_on_a_box_observation():
    for task in experts.TASKS:
        env = gymnasium.make(task)
        assert isinstance(env.action_space, gymnasium.spaces.Discrete)
        assert isinstance(env.observation_space, gymnasium.spaces.Box) and len(env.observation_space.shape) == 1
        env.close()
    assert set(LEAST_SUCCESSES) == set(experts.TASKS)


def test_a_run_is_a_demonstration():
    run = experts.run_expert("CartPole-v1", experts.load(experts.TASKS["CartPole-v1"]), seed=0)
    assert run.observations.shape == (len(run.actions) + 1, 4)
    assert run.truncated and not run.terminated and run.episode_return == 500.0 and run.outcome == "success"
    again = experts.run_expert("CartPole-v1", experts.load(experts.TASKS["CartPole-v1"]), seed=0)
    assert np.array_equal(run.observations, again.observations) and np.array_equal(run.actions, again.actions)


def test_an_expert_that_always_pushes_left_fails_by_acting():
    run = experts.run_expert("CartPole-v1", lambda env, observation: 0, seed=0)
    assert run.terminated and run.outcome == "failure"


@pytest.mark.parametrize("terminated, truncated, episode_return, success_return, outcome", [
    (False, True, 500.0, 475.0, "success"),    # CartPole balanced to the step limit
    (True, False, 10.0, 475.0, "failure"),     # CartPole's pole fell
    (True, False, 250.0, 200.0, "success"),    # LunarLander landed
    (True, False, -120.0, 200.0, "failure"),   # LunarLander crashed
    (False, True, -200.0, -110.0, "timeout"),  # MountainCar never reached the goal
])
def test_the_outcome_rule(terminated, truncated, episode_return, success_return, outcome):
    assert experts.episode_outcome(terminated, truncated, episode_return, success_return) == outcome


def test_an_episode_that_has_not_ended_has_no_outcome():
    with pytest.raises(ValueError, match="has not ended"):
        experts.episode_outcome(False, False, 0.0, 1.0)


@pytest.mark.parametrize("spec, message", [
    ("services.plant.experts.cartpole", "module:function"),
    ("no_such_module_here:expert", "cannot import"),
    ("services.plant.experts.cartpole:nothing", "has no function"),
])
def test_a_wrong_expert_name_is_refused(spec, message):
    with pytest.raises(ValueError, match=message):
        experts.load(spec)

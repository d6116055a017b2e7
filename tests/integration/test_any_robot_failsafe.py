"""The map-free fail-safe on a robot this project did not write (issue #28, item 4), in-process: the Bayesian policy
on a Gymnasium task with its shipped expert fails by inaction, not by action. docs/any-robot.md gives the figures."""

import pytest

pytest.importorskip("gymnasium")

from services.experiment import gym_offline  # noqa: E402


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_bayesian_policy_fails_by_inaction_on_cartpole(seed):
    task = gym_offline.GymTask("CartPole-v1")
    demos = gym_offline.demonstrations(task, n=10, seed=seed)
    policies = gym_offline.train(task, demos.pairs, seed=seed)
    rows, trials = gym_offline.table(task, policies, runs=10, seed=seed, kinds=["bayes"])
    row = rows["bayes"]
    assert row["failure"] <= 1, [(t.outcome, t.steps) for t in trials["bayes"]]
    assert row["success"] + row["help"] + row["failure"] == 10 and row["timeout"] == 0

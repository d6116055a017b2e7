"""Scripted experts for Gymnasium tasks: operator stand-ins, like shared.operator.ExpertOperator for the hexapod.

    from services.plant import experts
    run = experts.run_expert("CartPole-v1", experts.load("services.plant.experts.cartpole:expert"), seed=3)
    run.observations, run.actions, run.outcome     # (n + 1, d), (n,), "success" | "failure" | "timeout"

Each expert is a plain function ``expert(env_unwrapped, observation) -> action`` (the call shape of Gymnasium's
own ``lunar_lander.heuristic``): it may read the environment's constants (masses, forces, goal), as the hexapod's
expert sees the whole course, and decides from the observation. ``TASKS`` names the shipped expert of each task.

Outcome of an episode (``episode_outcome``): ``success`` when it ends, by termination or by truncation, with a
return of at least the task's success return (default: the env spec's ``reward_threshold``); otherwise ``failure``
when it terminated (the robot failed by acting) and ``timeout`` when it was truncated. Truncation counts as success
only through the return: CartPole's good outcome is balancing until the 500-step limit (return 500 ≥ 475), while a
MountainCar or Acrobot episode cut at its step limit has the lowest return the task has.

The experts need Gymnasium's environments (``pip install 'mimic[gym]'``); this package imports Gymnasium only in
``run_expert``.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from services.gym_experts import TASKS  # noqa: F401 (the registry's home: the teleop reads it too)

#: an expert: ``expert(env.unwrapped, observation) -> action``
Expert = Callable[[object, np.ndarray], int]
#: the outcomes of a Gymnasium episode (the hexapod's, on the wire, are shared.messages.OUTCOMES; issue #28 merges them)
EPISODE_OUTCOME_NAMES = ("success", "failure", "timeout")


def load(spec: str) -> Expert:
    """The expert named ``module:function`` (ValueError naming what is wrong with ``spec``)."""
    module_name, _, function_name = spec.partition(":")
    if not module_name or not function_name:
        raise ValueError(f"an expert is named module:function, got {spec!r}")
    try:
        module = importlib.import_module(module_name)
    except ImportError as error:
        raise ValueError(f"expert {spec!r}: cannot import {module_name!r} ({error})") from None
    expert = getattr(module, function_name, None)
    if not callable(expert):
        raise ValueError(f"expert {spec!r}: {module_name!r} has no function {function_name!r}")
    return expert


def episode_outcome(terminated: bool, truncated: bool, episode_return: float, success_return: float) -> str:
    """The outcome of an ended episode (module docstring): success, failure or timeout."""
    if not (terminated or truncated):
        raise ValueError("the episode has not ended: it is neither terminated nor truncated")
    if episode_return >= success_return:
        return "success"
    return "failure" if terminated else "timeout"


@dataclass(frozen=True)
class ExpertRun:
    """One episode of an expert: ``observations[t]`` is seen before ``actions[t]`` (the last one after the last
    action), so ``(observations[:-1], actions)`` is a demonstration ``(Z, C)`` in shared.models' convention."""

    observations: np.ndarray
    actions: np.ndarray
    episode_return: float
    terminated: bool
    truncated: bool
    outcome: str


def run_expert(env_id: str, expert: Expert, seed: int, success_return: float | None = None) -> ExpertRun:
    """One episode of ``expert`` on a fresh ``gymnasium.make(env_id)`` reset with ``seed``; ``success_return``
    defaults to the env spec's ``reward_threshold``."""
    import gymnasium

    env = gymnasium.make(env_id)
    try:
        if success_return is None:
            success_return = env.spec.reward_threshold
        if success_return is None:
            raise ValueError(f"{env_id} has no reward_threshold in its spec: give the success return")
        observation, _ = env.reset(seed=seed)
        observations, actions, total = [observation], [], 0.0
        terminated = truncated = False
        while not (terminated or truncated):
            action = int(expert(env.unwrapped, observation))
            observation, reward, terminated, truncated, _ = env.step(action)
            observations.append(observation)
            actions.append(action)
            total += float(reward)
    finally:
        env.close()
    return ExpertRun(np.asarray(observations, dtype=float), np.asarray(actions, dtype=int), total, bool(terminated),
                     bool(truncated), episode_outcome(terminated, truncated, total, success_return))

"""The experts of Gymnasium envs as operators, for the plant (its description's default widths), the teleop (the
demonstrations) and the in-process experiments: which expert each shipped task has, how an expert named
``module:function`` or ``path/to/file.py:function`` is loaded, and the operator that calls it.

    from services.gym_experts import GymOperator, TASKS, expert_for, load_expert
    operator = GymOperator(gymnasium.make("CartPole-v1"), expert_for("CartPole-v1"))   # the shipped expert
    mode = operator.act(observation)          # action a of expert(env.unwrapped, observation) is mode a + 1

An adapter below the services (pyproject.toml's layers): it imports no Gymnasium itself (the caller makes the env),
and the shipped experts (services/plant/experts/) are loaded by name, never imported here.
"""

from __future__ import annotations

import importlib
import importlib.util
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np

from shared.robot import mode_of_action

#: Gymnasium task id -> its shipped expert, as ``module:function``
TASKS = {
    "CartPole-v1": "services.plant.experts.cartpole:expert",
    "Acrobot-v1": "services.plant.experts.acrobot:expert",
    "MountainCar-v0": "services.plant.experts.mountain_car:expert",
    "LunarLander-v3": "services.plant.experts.lunar_lander:expert",
}


class GymOperator:
    """The expert operator of a Gymnasium env: ``expert(env.unwrapped, observation) -> action``, as a rollout's
    (and the teleop's) ``act(observation, height) -> mode``. ``env``: the env the expert reads its constants from
    (anything with ``unwrapped`` and a ``Discrete`` ``action_space``: a gymnasium env, or a ``GymPlant``, never
    stepped here). ``random_actions`` in [0, 1): the share of steps the operator takes a random action instead (a
    sloppy operator), drawn from the stream ``reset(seed=...)`` starts."""

    def __init__(self, env, expert: Callable, random_actions: float = 0.0):
        if not callable(expert):
            raise ValueError(f"the expert must be a callable (env.unwrapped, observation) -> action, got {expert!r}")
        if isinstance(random_actions, bool) or not isinstance(random_actions, (int, float)) \
                or not 0.0 <= random_actions < 1.0:
            raise ValueError(f"random_actions must be a share in [0, 1), got {random_actions!r}")
        self.env, self.expert, self.random_actions = env, expert, float(random_actions)
        self.n_actions = int(env.action_space.n)
        self._rng = np.random.default_rng()
        self._last: np.ndarray | None = None

    def reset(self, seed: int | None = None) -> None:
        self._rng = np.random.default_rng(seed)
        self._last = None

    def take_over(self, observation) -> None:
        """Drive on from ``observation`` after a policy's call for help: nothing to do, the expert decides from the
        observation alone (the interface of shared.operator.ExpertOperator.take_over)."""

    def act(self, observation: np.ndarray | None, height=None) -> int:
        """The expert's mode for ``observation``; None (the step delivered no reading) acts on the last one it had,
        as ``shared.operator.ExpertOperator`` does."""
        if observation is None:
            if self._last is None:
                raise ValueError("no observation yet this run: the expert acts on the last one it had, and had none")
            observation = self._last
        self._last = np.asarray(observation, dtype=float)
        if self.random_actions and self._rng.random() < self.random_actions:
            return mode_of_action(int(self._rng.integers(self.n_actions)))
        action = self.expert(self.env.unwrapped, self._last.copy())
        if isinstance(action, np.ndarray) and action.shape == ():
            action = action.item()
        if isinstance(action, (bool, np.bool_)) or not isinstance(action, (int, np.integer)) \
                or not 0 <= int(action) < self.n_actions:
            raise ValueError(f"the expert answered {action!r}; it must answer an action in 0..{self.n_actions - 1}")
        return mode_of_action(int(action))


def expert_for(env_id: str, spec: str | None = None) -> Callable:
    """The expert of env ``env_id``: ``spec`` (``load_expert``'s form), else the shipped one
    (``TASKS``); ValueError when there is neither."""
    spec = spec or TASKS.get(env_id)
    if spec is None:
        raise ValueError(f"no shipped expert for {env_id!r} (shipped: {sorted(TASKS)}); name one with --expert")
    return load_expert(spec)


def load_expert(spec: str) -> Callable:
    """The callable that ``spec`` names: ``package.module:function`` (imported) or ``path/to/file.py:function``
    (loaded from that file). ValueError saying what is wrong: the form, a missing module or file, a missing or
    uncallable attribute."""
    if not isinstance(spec, str) or spec.count(":") != 1 or not all(part.strip() for part in spec.split(":")):
        raise ValueError(f"an expert is 'module:function' or 'path/to/file.py:function', got {spec!r}")
    where, name = spec.split(":")
    if where.endswith(".py"):
        path = Path(where)
        if not path.is_file():
            raise ValueError(f"expert file {where!r} does not exist (from {spec!r})")
        module_name = f"mimic_expert_{path.stem}_{abs(hash(str(path.resolve())))}"
        loader = importlib.util.spec_from_file_location(module_name, path)
        module = importlib.util.module_from_spec(loader)
        sys.modules[module_name] = module
        try:
            loader.loader.exec_module(module)
        except Exception as error:
            del sys.modules[module_name]
            raise ValueError(f"expert file {where!r} failed to load: {type(error).__name__}: {error}") from error
    else:
        try:
            module = importlib.import_module(where)
        except ImportError as error:
            raise ValueError(f"expert module {where!r} cannot be imported: {error}") from error
    function = getattr(module, name, None)
    if function is None:
        raise ValueError(f"{where!r} has no attribute {name!r} (from {spec!r})")
    if not callable(function):
        raise ValueError(f"{spec!r} is a {type(function).__name__}, not a callable (env.unwrapped, observation) -> action")
    return function

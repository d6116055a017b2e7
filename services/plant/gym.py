"""A Gymnasium environment as a plant: the robot is any env with a ``Discrete`` action space and a ``Box``
observation, stepped one mode at a time with the interface of ``HexapodSim`` (services/plant/sim.py), so the same
``rollout`` and the same episode policy drive it.

    from services.plant.gym import GymOperator, GymPlant, load_expert, mode_of_action
    plant = GymPlant("MountainCar-v0", observation_noise=0.01, conditions=PlantConditions(dropout=0.2))
    observation, info = plant.reset(seed=7)                # the env's reset(seed=7)
    observation, _, terminated, truncated, info = plant.step(mode_of_action(2))   # info["outcome"]
    expert = load_expert("my_experts.py:mountain_car")     # or "package.module:function"
    operator = GymOperator(plant, expert)                   # act(observation, height) -> mode, for rollout
    spec = robot_spec("CartPole-v1")                        # its description, as the plant service names it

The operator and the expert loader live in services/gym_experts.py (the teleop uses them too); they are imported
here as well. ``BusGymPlant`` is the plant as the plant service (services/plant/service.py) steps it.

Modes and actions: the policies' mode codes are the hexapod's walking modes 1..6 (``shared.gait.check_code``; the
models and the baselines learn any codes but −1, the policies start from a walking mode). One rule maps them:
action ``a`` is mode ``a + 1``, so an env may have at most six actions, and −1 (help) is never an action.

Outcomes: ``help`` when the policy called for help (the env is not stepped); otherwise the outcome of the ended
episode by the experts' rule (``services.plant.experts.episode_outcome``): ``success`` when it ends with a return
at least ``success_return`` (default: the env spec's ``reward_threshold``; CartPole's success is balancing until
its step limit), else ``failure`` when it terminated (the robot failed by acting) and ``timeout`` when it was
truncated (its ``TimeLimit``).

Observations: the observation is the state the policies track (the hexapod's pose). ``PlantConditions`` apply as
far as they mean something here: ``mocap_noise_scale`` multiplies ``observation_noise`` (a Gaussian std per
dimension, default 0: the env's exact observation), ``dropout`` loses readings, ``latency_steps`` delays them;
``occlude_overhead`` and ``slip_scale`` belong to the hexapod's course and gait and are refused. The reset
observation is always delivered, as the hexapod's start pose is. Randomness: the env's own stream is seeded by
``reset(seed=...)``, the plant's noise and dropouts by a stream spawned from the same seed.
"""

from __future__ import annotations

import math
from collections import deque

import gymnasium
import numpy as np

from services.gym_experts import GymOperator, expert_for, load_expert  # noqa: F401 (the plant's operator)
from services.plant.experts import episode_outcome
from services.plant.sim import PlantConditions, rollout
from shared import gait, messages
from shared.robot import RobotSpec, action_of_mode, gym_spec, mode_of_action
from shared.training import demonstration_widths, measurement_std_of

#: the largest action count: action a is mode a + 1, and the policies' modes are the walking modes
MAX_ACTIONS = len(gait.WALK_MODES)
#: the expert's runs (env seeds 0, 1, ...) whose successful ones set a description's default kernel widths
SPEC_RUNS = 10


class GymPlant:
    """A Gymnasium env stepped one mode at a time (module docstring); ``reset`` must be called before ``step``.

    ``env``: an env id (``gymnasium.make``) or an env; ``success_return``: the return an episode must reach to end
    in success (None: the spec's ``reward_threshold``, which must then exist); ``observation_noise``: the std of the
    Gaussian observation error, one for every dimension or one per dimension; ``max_steps``: the episode's step
    limit (None: the env's own ``TimeLimit``); ``conditions``: the faults that apply (module docstring).
    """

    #: no course map: the Bayesian policy's step guard has nothing to check against
    course = None

    def __init__(self, env: str | gymnasium.Env, success_return: float | None = None, observation_noise=0.0,
                 max_steps: int | None = None, conditions: PlantConditions = PlantConditions()):
        if not isinstance(conditions, PlantConditions):
            raise ValueError(f"conditions must be a PlantConditions, got {type(conditions).__name__}")
        inapplicable = [name for name, default in (("occlude_overhead", False), ("slip_scale", 1.0))
                        if getattr(conditions, name) != default]
        if inapplicable:
            raise ValueError(f"conditions {inapplicable} belong to the hexapod's course and gait; a Gymnasium plant "
                             "takes observation noise (mocap_noise_scale), dropout and latency_steps")
        if max_steps is not None and (isinstance(max_steps, bool) or not isinstance(max_steps, int) or max_steps < 1):
            raise ValueError(f"max_steps must be None or a positive int, got {max_steps!r}")
        if isinstance(env, str):
            limit = {} if max_steps is None else {"max_episode_steps": max_steps}
            env = gymnasium.make(env, **limit)
        elif max_steps is not None:
            env = gymnasium.wrappers.TimeLimit(env, max_episode_steps=max_steps)
        if not isinstance(env.action_space, gymnasium.spaces.Discrete) or not 1 <= env.action_space.n <= MAX_ACTIONS:
            raise ValueError(f"a Gymnasium plant needs a Discrete action space of 1..{MAX_ACTIONS} actions (action a "
                             f"is mode a + 1), got {env.action_space}")
        if env.action_space.start != 0:
            raise ValueError(f"the env's actions must start at 0, got start={env.action_space.start}")
        space = env.observation_space
        if not isinstance(space, gymnasium.spaces.Box) or len(space.shape) != 1:
            raise ValueError(f"a Gymnasium plant needs a flat Box observation, got {space}")
        self.env = env
        self.n_dims = int(space.shape[0])
        spec = env.spec
        threshold = success_return if success_return is not None else getattr(spec, "reward_threshold", None)
        if threshold is None or isinstance(threshold, bool) or not isinstance(threshold, (int, float)) \
                or not math.isfinite(threshold):
            raise ValueError(f"the success return must be a finite number; {getattr(spec, 'id', env)!r} has no "
                             f"reward_threshold, so give one (success_return / --success-return), got {threshold!r}")
        self.success_return = float(threshold)
        noise = np.broadcast_to(np.asarray(observation_noise, dtype=float), (self.n_dims,)) \
            if np.ndim(observation_noise) == 0 else np.asarray(observation_noise, dtype=float)
        if noise.shape != (self.n_dims,) or not np.all(np.isfinite(noise)) or np.any(noise < 0):
            raise ValueError(f"observation_noise must be one std >= 0 or {self.n_dims} of them, got {observation_noise!r}")
        self.observation_noise = noise.copy()
        self.conditions = conditions
        self._noise_std = self.observation_noise * conditions.mocap_noise_scale
        self._rng = np.random.default_rng()
        self._observation: np.ndarray | None = None
        self._outcome: str | None = None

    @property
    def n_actions(self) -> int:
        return int(self.env.action_space.n)

    @property
    def action_space(self):
        """The env's action space (a ``GymOperator`` takes the plant for its env)."""
        return self.env.action_space

    @property
    def unwrapped(self):
        """The env itself, as the experts read it."""
        return self.env.unwrapped

    @property
    def modes(self) -> tuple[int, ...]:
        """The mode codes of the env's actions."""
        return tuple(mode_of_action(a) for a in range(self.n_actions))

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        """Start an episode: the env's ``reset(seed=seed)``; ``seed`` also restarts the plant's noise stream (None
        keeps both streams). The only option is ``start``, which must be None: the env draws its own start."""
        options = dict(options or {})
        unknown = sorted(set(options) - {"start"})
        if unknown or options.get("start") is not None:
            raise ValueError(f"a Gymnasium plant takes no reset options but start=None (the env draws its start from "
                             f"the seed), got {options!r}")
        if seed is not None:
            self._rng = np.random.default_rng(np.random.SeedSequence([int(seed), 1]))
        observation, _ = self.env.reset(seed=seed)
        self._observation = self._state(observation)
        self._return, self._steps, self._outcome = 0.0, 0, None
        self._readings: deque[np.ndarray | None] = deque(maxlen=self.conditions.latency_steps + 1)
        return self._measure(), self._info(measured_seq=0)

    def step(self, mode: int) -> tuple[np.ndarray | None, float, bool, bool, dict]:
        """Execute one command: action ``mode - 1`` of the env, or HELP (-1), which ends the run unstepped."""
        if self._observation is None:
            raise RuntimeError("call reset() before step()")
        if self._outcome is not None:
            raise RuntimeError(f"the run has ended with {self._outcome!r}; call reset() to start another")
        mode = gait.check_code(mode)
        self._steps += 1
        reward = 0.0
        if mode == gait.HELP:
            self._outcome = "help"
        else:
            action = action_of_mode(mode)
            if action >= self.n_actions:
                raise ValueError(f"mode {mode} is action {action}; the env has actions 0..{self.n_actions - 1}")
            observation, reward, terminated, truncated, _ = self.env.step(action)
            self._observation = self._state(observation)
            reward = float(reward)
            self._return += reward
            if terminated or truncated:
                self._outcome = episode_outcome(terminated, truncated, self._return, self.success_return)
        self._readings.append(self._reading())
        delivered = self._readings[0] if len(self._readings) == self._readings.maxlen else None
        measured_seq = None if delivered is None else self._steps - self.conditions.latency_steps
        return (delivered, reward, self._outcome in ("success", "failure", "help"), self._outcome == "timeout",
                self._info(measured_seq))

    @property
    def true_pose(self) -> np.ndarray:
        """The env's last observation, exact (the state the plant's measurements are noisy readings of)."""
        return self._observation.copy()

    def _state(self, observation) -> np.ndarray:
        state = np.asarray(observation, dtype=float).reshape(-1)
        if state.shape != (self.n_dims,) or not np.all(np.isfinite(state)):
            raise ValueError(f"the env returned an observation that is not {self.n_dims} finite numbers: {observation!r}")
        return state

    def _measure(self) -> np.ndarray:
        return self._observation + self._rng.normal(0.0, 1.0, self.n_dims) * self._noise_std

    def _reading(self) -> np.ndarray | None:
        """The reading after a step: noise drawn always, the dropout draw only when dropouts are on (as the
        hexapod's plant draws them)."""
        measured = self._measure()
        dropout = self.conditions.dropout
        if dropout > 0.0 and self._rng.random() < dropout:
            return None
        return measured

    def _info(self, measured_seq: int | None) -> dict:
        return {"true_pose": self.true_pose, "return": self._return, "steps": self._steps, "outcome": self._outcome,
                "measured_seq": measured_seq}


def robot_spec(env_id: str, expert: str | None = None, success_return: float | None = None,
               runs: int = SPEC_RUNS) -> RobotSpec:
    """The description of env ``env_id`` (``shared.robot.gym_spec``: its observation's entries, a mode per action)
    with default kernel widths and measurement model as ``services.experiment.gym_offline`` chooses them
    (``shared.training.demonstration_widths`` and ``measurement_std_of``, no observation noise), on the states of
    the successful ones of ``runs`` runs of its expert (``expert_for``) on env seeds 0, 1, ... . The same env, expert
    and success return give the same description, so every plant of the env so started names one robot. ValueError when the expert
    succeeds in none of them (give a training request its own ``bandwidth`` then, or another ``--expert``)."""
    plant = GymPlant(env_id, success_return)
    operator = GymOperator(plant, expert_for(env_id, expert))
    pairs = []
    for seed in range(runs):
        operator.reset(seed=seed)
        run = rollout(plant, operator.act, seed=seed, feedback="true")
        if run.outcome == "success":
            pairs.append((run.measured_poses[:-1], run.modes))
    if not pairs:
        raise ValueError(f"the expert of {env_id!r} succeeded in none of its {runs} runs (env seeds 0..{runs - 1}); "
                         "its description's kernel widths are learned from the successful ones")
    widths = demonstration_widths(pairs)
    return gym_spec(env_id, plant.n_dims, plant.n_actions, widths, measurement_std_of(widths, plant.observation_noise))


#: a Gymnasium episode's outcome -> the plant service's outcome event: a success reaches the goal, a failure (the
#: robot failed by acting) is the hexapod's collision
EVENT_KIND_OF_OUTCOME = {"success": messages.EventKind.GOAL, "failure": messages.EventKind.COLLISION,
                         "help": messages.EventKind.HELP, "timeout": messages.EventKind.TIMEOUT}


class BusGymPlant(GymPlant):
    """A ``GymPlant`` as the plant service (services/plant/service.py) steps it: ``info["outcome"]`` is the
    outcome event's kind (``EVENT_KIND_OF_OUTCOME``; the Gymnasium outcome stays in ``info["gym_outcome"]``), the
    gait height is "high" (a pose message names one) and the episode's return travels as ``info["return"]``."""

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        observation, info = super().reset(seed=seed, options=options)
        return observation, self._bus(info)

    def step(self, mode: int) -> tuple[np.ndarray | None, float, bool, bool, dict]:
        observation, reward, terminated, truncated, info = super().step(mode)
        return observation, reward, terminated, truncated, self._bus(info)

    @staticmethod
    def _bus(info: dict) -> dict:
        outcome = info["outcome"]
        return {**info, "height": gait.HEIGHTS[0], "gym_outcome": outcome,
                "outcome": None if outcome is None else str(EVENT_KIND_OF_OUTCOME[outcome])}

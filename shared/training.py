"""Training presets and the one mapping from a training request to the model's parameters.

    from shared import training
    params = training.resolve_params({"nu": 0.5})               # the default preset ("hexapod") with ν = 0.5
    params = training.resolve_params({}, preset="paper")        # HybridModel()'s own defaults
    model = training.build_model(params).fit([(Z, C), ...])

The parameters are ``HybridModel``'s, in the JSON/msgpack form of ``shared.models.encode_params``: the form the
model blob's "hyper" section and the trainer's model record store. A request is a mapping of overrides on top
of a preset:

* "paper": the estimator's constructor defaults, i.e. the settings of Virani et al. (2017);
* "hexapod" (the default): the settings measured best on the hexapod inspection course (README "Hexapod"):
  the robot description's (shared/robot.py ``HEXAPOD``) per-axis widths (x m, y m, θ rad), ν = 1, the pooled mode rule, a kernel on every decision pose, the robot
  standing in HS before its first command, θ periodic on [-π, π), the state model predicting moves from where
  the robot is (``state_moves="displacement"``).
"""

from __future__ import annotations

import copy
from collections.abc import Mapping, Sequence

import numpy as np

from shared.models import PARAM_NAMES, HybridModel, decode_params, encode_params
from shared.robot import HEXAPOD as HEXAPOD_ROBOT
from shared.robot import RobotSpec

PAPER = "paper"
HEXAPOD = "hexapod"
PRESET_NAMES = (HEXAPOD, PAPER)
DEFAULT_PRESET = HEXAPOD

_PRESETS = {
    PAPER: encode_params(HybridModel().get_params()),
    HEXAPOD: encode_params({
        **HybridModel().get_params(),
        "bandwidth": list(HEXAPOD_ROBOT.bandwidth),
        "nu": 1.0,
        "mode_pooling": 1.0,
        "mode_density": "kernel",
        "initial_mode": HEXAPOD_ROBOT.initial_mode,
        "periodic": HEXAPOD_ROBOT.periodic,
        "state_moves": "displacement",
    }),
}


#: the parameters of the "hexapod" preset that describe the robot rather than the method: a robot description
#: (shared/robot.py) gives its own
ROBOT_PARAMS = ("bandwidth", "periodic", "initial_mode")


def preset_params(name: str, robot: RobotSpec = HEXAPOD_ROBOT) -> dict:
    """The parameters of preset ``name`` (a fresh copy); the "hexapod" preset takes ``robot``'s kernel widths,
    periodic dimensions and initial mode (``ROBOT_PARAMS``), which for the hexapod are its own."""
    if name not in _PRESETS:
        raise ValueError(f"unknown training preset {name!r}; expected one of {PRESET_NAMES}")
    params = copy.deepcopy(_PRESETS[name])
    if name == HEXAPOD and robot != HEXAPOD_ROBOT:
        params.update(encode_params({**decode_params(params), "bandwidth": list(robot.bandwidth),
                                     "periodic": robot.periodic, "initial_mode": robot.initial_mode}))
    return params


def resolve_params(overrides: Mapping | None = None, preset: str | None = None,
                   robot: RobotSpec = HEXAPOD_ROBOT) -> dict:
    """The model's parameters for a training request on ``robot``: preset ``preset`` (default ``DEFAULT_PRESET``)
    with ``overrides`` (parameter name -> value, in the encoded form) on top, validated and canonical.

    ValueError names an unknown key, or the parameter whose value is wrong and what it must be.
    """
    base = preset_params(DEFAULT_PRESET if preset is None else preset, robot)
    overrides = {} if overrides is None else overrides
    if not isinstance(overrides, Mapping):
        raise ValueError(f"training overrides must be a mapping of parameter names to values, got {overrides!r}")
    unknown = sorted(map(str, set(overrides) - set(PARAM_NAMES)))
    if unknown:
        raise ValueError(f"unknown training parameter(s) {unknown}; expected some of {list(PARAM_NAMES)}")
    params = encode_params(decode_params({**base, **overrides}))
    widths = params["bandwidth"]
    if isinstance(widths, list) and len(widths) != robot.n_dims:
        raise ValueError(f"bandwidth has {len(widths)} widths; the {robot.name}'s state has {robot.n_dims} "
                         f"dimensions {robot.dim_names}")
    beyond = sorted(item["dim"] for item in params["periodic"] if item["dim"] >= robot.n_dims)
    if beyond:
        raise ValueError(f"periodic dimension(s) {beyond} beyond the {robot.name}'s state {robot.dim_names}")
    return params


def build_model(params: Mapping) -> HybridModel:
    """The unfitted ``HybridModel`` with parameters ``params`` (every parameter, encoded as ``resolve_params``
    gives them)."""
    return HybridModel(**decode_params(params))


#: kernel widths learned from demonstrations (a robot without measured widths, a Gymnasium env): this many times
#: Scott's rule on the demonstrated states (docs/any-robot.md: 2 × gave the coverage rule its reach)
BANDWIDTH_SCALE = 2.0
#: the Bayesian policy's measurement model beyond the plant's observation noise, in kernel widths
MEASUREMENT_SHARE = 0.25


def demonstration_widths(pairs: Sequence, scale: float = BANDWIDTH_SCALE) -> list[float]:
    """Per-dimension kernel widths of demonstrations ``pairs`` [(Z, C), ...]: ``scale`` × Scott's rule on every
    measured state, with the standard deviation (a contact flag of 0s and 1s has no interquartile spread) and a
    dimension that never moves taken as spread 1."""
    states = np.concatenate([np.asarray(Z, dtype=float) for Z, _ in pairs])
    states = states[~np.isnan(states).any(axis=1)]
    if not len(states):
        raise ValueError("kernel widths need at least one measured demonstrated state")
    spread = states.std(axis=0)
    widths = scale * np.where(spread > 0, spread, 1.0) * len(states) ** (-1.0 / (states.shape[1] + 4))
    return [float(h) for h in widths]


def measurement_std_of(bandwidth: Sequence[float], observation_noise=0.0) -> tuple[float, ...]:
    """The measurement model's std per dimension on a robot with widths ``bandwidth``: the observation noise and
    ``MEASUREMENT_SHARE`` of a kernel width on top (in quadrature)."""
    h = np.asarray(bandwidth, dtype=float)
    noise = np.broadcast_to(np.asarray(observation_noise, dtype=float), h.shape)
    return tuple(float(s) for s in np.sqrt(noise ** 2 + (MEASUREMENT_SHARE * h) ** 2))

"""What a robot is, as the learning and the services need to know it: its state, its modes and its safety knowledge.

    from shared.robot import HEXAPOD, PIPE, RobotSpec, spec_named
    HEXAPOD.n_dims, HEXAPOD.dim_names, HEXAPOD.mode_codes      # 3, ("x", "y", "theta"), (1, 2, 3, 4, 5, 6)
    HEXAPOD.periodic                                           # {2: (-π, π)}, the form HybridModel takes
    spec = RobotSpec.from_dict(HEXAPOD.to_dict())              # validated; ValueError naming what is wrong
    spec_named("pipe") is PIPE
    gym_spec("CartPole-v1", n_dims=4, n_actions=2, bandwidth=..., measurement_std=...)   # name "gym:CartPole-v1"

A ``RobotSpec`` is plain data (no pickle): it travels in every model bundle (shared/bundle.py), every recording's
metadata and every episode's reset event, so a model, a recording and a policy all say which robot they are for.
The state is one vector per pose (``StateDim`` per entry: name, unit, and the ``[low, high)`` range of a periodic
one); the modes are the integer codes the robot executes (``RobotMode``: code and name), never ``help_code``,
the code that stops the robot and calls for help. ``initial_mode`` is the mode the robot stands in before its
first command. ``bandwidth`` and ``measurement_std`` are the default kernel widths of the learned densities
and the measurement model's std, one per dimension. ``step_guard`` says whether the robot knows its own safety:
the hexapod knows its course's map and the nominal step of each gait (shared/gait.py), from which the step guard
(shared/guard.py) refuses a commanded step that would hit something; a robot without that knowledge relies on
the fail-safes learned from the demonstrations alone.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass

from shared import gait

#: the version of ``RobotSpec.to_dict``'s form
SPEC_VERSION = 1
#: how many state dimensions a bus pose carries in x, y, θ (shared/messages.py Pose; a longer state travels whole in
#: its ``state``)
POSE_DIMS = 3
MAX_NAME_CHARS = 64
MAX_DIMS = 64
MAX_MODES = 64
_FIELDS = {"version", "name", "dims", "modes", "initial_mode", "help_code", "bandwidth", "measurement_std",
           "step_guard"}


def _name(value, what: str) -> str:
    if not isinstance(value, str) or not 0 < len(value) <= MAX_NAME_CHARS or not value.isprintable():
        raise ValueError(f"{what} must be printable text of 1 to {MAX_NAME_CHARS} characters, got {value!r}")
    return value


def _code(value, what: str) -> int:
    """An integer mode code; an integral float (as a JSON or msgpack round trip may give) is taken as its int."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not float(value).is_integer():
        raise ValueError(f"{what} must be an integer, got {value!r}")
    if abs(value) >= 2**31:
        raise ValueError(f"{what} must fit in 32 bits, got {value!r}")
    return int(value)


def _positive(values, n: int, what: str) -> tuple[float, ...]:
    if not isinstance(values, (list, tuple)) or len(values) != n:
        raise ValueError(f"{what} must be {n} positive numbers, one per state dimension, got {values!r}")
    if not all(not isinstance(v, bool) and isinstance(v, (int, float)) and math.isfinite(v) and v > 0
               for v in values):
        raise ValueError(f"{what} must be positive finite numbers, got {values!r}")
    return tuple(float(v) for v in values)


@dataclass(frozen=True)
class StateDim:
    """One entry of the state vector: its name, its unit and, for a periodic one (an angle), its range
    ``[low, high)``."""

    name: str
    unit: str = ""
    period: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        _name(self.name, "a state dimension's name")
        if not isinstance(self.unit, str) or len(self.unit) > MAX_NAME_CHARS:
            raise ValueError(f"state dimension {self.name!r}: unit must be text of at most {MAX_NAME_CHARS} "
                             f"characters, got {self.unit!r}")
        if self.period is not None:
            period = self.period
            if (not isinstance(period, (list, tuple)) or len(period) != 2
                    or not all(not isinstance(v, bool) and isinstance(v, (int, float)) and math.isfinite(v)
                               for v in period) or not period[1] > period[0]):
                raise ValueError(f"state dimension {self.name!r}: period must be None or finite [low, high) with "
                                 f"high > low, got {period!r}")
            object.__setattr__(self, "period", (float(period[0]), float(period[1])))


@dataclass(frozen=True)
class RobotMode:
    """One mode the robot executes: its integer code (on the wire and as a model's label) and its name."""

    code: int
    name: str

    def __post_init__(self) -> None:
        object.__setattr__(self, "code", _code(self.code, "a mode code"))
        _name(self.name, f"mode {self.code}'s name")


@dataclass(frozen=True)
class RobotSpec:
    """A robot's description (see the module docstring); the constructor checks that its parts fit together."""

    name: str
    dims: tuple[StateDim, ...]
    modes: tuple[RobotMode, ...]
    initial_mode: int
    bandwidth: tuple[float, ...]
    measurement_std: tuple[float, ...]
    help_code: int = gait.HELP
    step_guard: bool = False

    def __post_init__(self) -> None:
        _name(self.name, "the robot's name")
        if not isinstance(self.dims, tuple) or not 0 < len(self.dims) <= MAX_DIMS \
                or not all(isinstance(dim, StateDim) for dim in self.dims):
            raise ValueError(f"robot {self.name!r}: dims must be a tuple of 1 to {MAX_DIMS} StateDim, got {self.dims!r}")
        if len({dim.name for dim in self.dims}) != len(self.dims):
            raise ValueError(f"robot {self.name!r}: state dimension names repeat: {[d.name for d in self.dims]}")
        if not isinstance(self.modes, tuple) or not 0 < len(self.modes) <= MAX_MODES \
                or not all(isinstance(mode, RobotMode) for mode in self.modes):
            raise ValueError(f"robot {self.name!r}: modes must be a tuple of 1 to {MAX_MODES} RobotMode, "
                             f"got {self.modes!r}")
        codes = [mode.code for mode in self.modes]
        if len(set(codes)) != len(codes) or len({mode.name for mode in self.modes}) != len(codes):
            raise ValueError(f"robot {self.name!r}: mode codes and names must be distinct, got {self.modes!r}")
        object.__setattr__(self, "help_code", _code(self.help_code, "the help code"))
        if self.help_code in codes:
            raise ValueError(f"robot {self.name!r}: the help code {self.help_code} is one of its modes {codes}")
        object.__setattr__(self, "initial_mode", _code(self.initial_mode, "the initial mode"))
        if self.initial_mode not in codes:
            raise ValueError(f"robot {self.name!r}: initial mode {self.initial_mode} is none of its modes {codes}")
        n = len(self.dims)
        object.__setattr__(self, "bandwidth", _positive(self.bandwidth, n, f"robot {self.name!r}: bandwidth"))
        object.__setattr__(self, "measurement_std",
                           _positive(self.measurement_std, n, f"robot {self.name!r}: measurement_std"))
        if not isinstance(self.step_guard, bool):
            raise ValueError(f"robot {self.name!r}: step_guard must be true or false, got {self.step_guard!r}")

    @property
    def n_dims(self) -> int:
        return len(self.dims)

    @property
    def dim_names(self) -> tuple[str, ...]:
        return tuple(dim.name for dim in self.dims)

    @property
    def mode_codes(self) -> tuple[int, ...]:
        return tuple(mode.code for mode in self.modes)

    @property
    def periodic(self) -> dict[int, tuple[float, float]]:
        """``{dimension: (low, high)}`` of the periodic dimensions, the form ``HybridModel(periodic=...)`` takes."""
        return {i: dim.period for i, dim in enumerate(self.dims) if dim.period is not None}

    def state_of_pose(self, measurement, state=None) -> tuple[float, ...] | None:
        """The robot's state in a pose message: ``measurement`` its (x, y, θ), ``state`` its ``state`` field.
        A state of up to ``POSE_DIMS`` dimensions is the measurement's first ``n_dims`` entries (the pipe's
        position is x), a longer one the ``state`` field (``pose_fields``); None (no measurement) stays None.
        ValueError for a pose that does not carry this robot's state."""
        if measurement is None:
            return None
        if self.n_dims <= POSE_DIMS:
            return tuple(measurement[: self.n_dims])
        if state is None or len(state) != self.n_dims:
            raise ValueError(f"robot {self.name!r} has {self.n_dims} state dimensions; the pose carries "
                             f"{'no state' if state is None else f'a state of {len(state)}'}")
        return tuple(float(v) for v in state)

    def pose_of_state(self, state) -> tuple[float, ...]:
        """A state of this robot as a pose message's (x, y, θ) (``state_of_pose`` undone for up to ``POSE_DIMS``
        dimensions): the entries the robot has not are 0; a longer state gives its first three."""
        state = tuple(float(v) for v in state)
        if len(state) != self.n_dims:
            raise ValueError(f"robot {self.name!r}: a state of {len(state)} values is no pose of {self.n_dims}")
        return state[:POSE_DIMS] + (0.0,) * (POSE_DIMS - self.n_dims)

    def pose_fields(self, measured) -> tuple[float, float, float, tuple[float, ...] | None]:
        """A measured state as a pose message's (x, y, θ, state): a state of up to ``POSE_DIMS`` dimensions in
        x, y, θ (a simulator may give it padded to three already, as the pipe's does) and no ``state``; a longer
        one whole in ``state``, its first three entries in x, y, θ (what a view of poses draws)."""
        values = tuple(float(v) for v in measured)
        if self.n_dims <= POSE_DIMS:
            if len(values) not in (self.n_dims, POSE_DIMS):
                raise ValueError(f"robot {self.name!r}: a measurement of {len(values)} values is no pose of "
                                 f"{self.n_dims}")
            x, y, theta = values + (0.0,) * (POSE_DIMS - len(values))
            return x, y, theta, None
        x, y, theta = self.pose_of_state(values)
        return x, y, theta, values

    def mode_name(self, code: int) -> str:
        """The name of mode ``code`` ("HELP" for the help code); ValueError for a code the robot has not."""
        if code == self.help_code:
            return "HELP"
        for mode in self.modes:
            if mode.code == code:
                return mode.name
        raise ValueError(f"robot {self.name!r} has no mode {code!r}; its modes are {list(self.mode_codes)}")

    def describe(self) -> str:
        """One line for a reader: ``hexapod: state (x m, y m, theta rad), modes HS=1, ...``."""
        dims = ", ".join(f"{d.name} {d.unit}".strip() for d in self.dims)
        modes = ", ".join(f"{m.name}={m.code}" for m in self.modes)
        return f"{self.name}: state ({dims}), modes {modes}"

    def to_dict(self) -> dict:
        """Plain data (lists, numbers, text, booleans) for msgpack and JSON; ``from_dict`` reads it back."""
        return {
            "version": SPEC_VERSION,
            "name": self.name,
            "dims": [{"name": d.name, "unit": d.unit, "period": None if d.period is None else list(d.period)}
                     for d in self.dims],
            "modes": [{"code": m.code, "name": m.name} for m in self.modes],
            "initial_mode": self.initial_mode,
            "help_code": self.help_code,
            "bandwidth": list(self.bandwidth),
            "measurement_std": list(self.measurement_std),
            "step_guard": self.step_guard,
        }

    @classmethod
    def from_dict(cls, data) -> RobotSpec:
        """A description from ``to_dict``'s form; ValueError naming what is missing, extra or malformed."""
        if not isinstance(data, dict):
            raise ValueError(f"a robot description is a map, got {type(data).__name__}")
        if set(data) != _FIELDS:
            raise ValueError(f"a robot description has the fields {sorted(_FIELDS)}; missing "
                             f"{sorted(_FIELDS - set(data))}, unexpected {sorted(map(str, set(data) - _FIELDS))}")
        if data["version"] != SPEC_VERSION:
            raise ValueError(f"unsupported robot description version {data['version']!r}, expected {SPEC_VERSION}")
        dims, modes = data["dims"], data["modes"]
        if not isinstance(dims, list) or not all(isinstance(d, dict) and set(d) == {"name", "unit", "period"}
                                                 for d in dims):
            raise ValueError(f"dims must be a list of {{'name', 'unit', 'period'}} maps, got {dims!r}")
        if not isinstance(modes, list) or not all(isinstance(m, dict) and set(m) == {"code", "name"} for m in modes):
            raise ValueError(f"modes must be a list of {{'code', 'name'}} maps, got {modes!r}")
        for key in ("bandwidth", "measurement_std"):
            if not isinstance(data[key], list):
                raise ValueError(f"{key} must be a list of numbers, got {data[key]!r}")
        return cls(
            name=data["name"],
            dims=tuple(StateDim(d["name"], d["unit"], None if d["period"] is None else tuple(d["period"]))
                       for d in dims),
            modes=tuple(RobotMode(m["code"], m["name"]) for m in modes),
            initial_mode=data["initial_mode"],
            bandwidth=tuple(data["bandwidth"]),
            measurement_std=tuple(data["measurement_std"]),
            help_code=data["help_code"],
            step_guard=data["step_guard"],
        )


#: the hexapod of paper §5: pose (x, y, θ), the six gaits of shared/gait.py, standing high (HS) before its first
#: command; the kernel widths measured best on its course (README "Hexapod"), the policy's mocap model; it knows
#: its course's map and its gaits' nominal steps (the step guard)
HEXAPOD = RobotSpec(
    name="hexapod",
    dims=(StateDim("x", "m"), StateDim("y", "m"), StateDim("theta", "rad", (-math.pi, math.pi))),
    modes=tuple(RobotMode(code, gait.MODE_NAMES[code]) for code in gait.WALK_MODES),
    initial_mode=gait.HS,
    bandwidth=(0.04, 0.04, 0.07),
    measurement_std=(0.01, 0.01, 0.02),
    step_guard=True,
)

#: the 1-D pipe robot of paper §4 (shared/pipe.py): its position along the pipe, fast (1) and slow (2), starting
#: fast; the pipe experiment's default kernel width and the authors' measurement model (std √0.05); no map, no
#: step guard
PIPE = RobotSpec(
    name="pipe",
    dims=(StateDim("x", "m"),),
    modes=(RobotMode(1, "FAST"), RobotMode(2, "SLOW")),
    initial_mode=1,
    bandwidth=(0.01,),
    measurement_std=(0.05**0.5,),
)

#: how a Gymnasium env's description is named: ``gym:<env id>``
GYM_PREFIX = "gym:"


def mode_of_action(action: int) -> int:
    """The mode code of a Gymnasium env's action ``action``: action a is mode a + 1, so that the policies' modes
    are the walking modes 1..6 (shared.gait) and −1 (help) is never an action; at most six actions."""
    if isinstance(action, bool) or not isinstance(action, numbers.Integral) \
            or not 0 <= int(action) < len(gait.WALK_MODES):
        raise ValueError(f"an action must be an integer in 0..{len(gait.WALK_MODES) - 1}, got {action!r}")
    return int(action) + 1


def action_of_mode(mode: int) -> int:
    """The action of walking mode ``mode`` (``mode_of_action`` undone); ValueError for −1 (help) and anything not
    a mode."""
    mode = gait.check_code(mode)
    if mode == gait.HELP:
        raise ValueError("mode -1 calls for help; it is no action of the env")
    return mode - 1


def gym_spec(env_id: str, n_dims: int, n_actions: int, bandwidth, measurement_std) -> RobotSpec:
    """The description of Gymnasium env ``env_id`` (named ``gym:<env id>``): a state of ``n_dims`` observation
    entries ``o0``, ``o1``, … (none periodic: an env carries its angles as cos/sin where it has them), one mode per
    action (``mode_of_action``, named ``a0``, ``a1``, …), standing in the mode of action 0 before the first command,
    no map and so no step guard; ``bandwidth`` and ``measurement_std`` are its defaults (services/plant/gym.py
    ``robot_spec`` learns them from the env's expert)."""
    if not isinstance(env_id, str) or not env_id:
        raise ValueError(f"a Gymnasium env id is non-empty text, got {env_id!r}")
    if isinstance(n_actions, bool) or not isinstance(n_actions, int) or not 1 <= n_actions <= len(gait.WALK_MODES):
        raise ValueError(f"a Gymnasium robot has 1 to {len(gait.WALK_MODES)} actions (action a is mode a + 1), "
                         f"got {n_actions!r}")
    if isinstance(n_dims, bool) or not isinstance(n_dims, int) or not 0 < n_dims <= MAX_DIMS:
        raise ValueError(f"a Gymnasium robot's observation has 1 to {MAX_DIMS} entries, got {n_dims!r}")
    return RobotSpec(
        name=GYM_PREFIX + env_id,
        dims=tuple(StateDim(f"o{i}") for i in range(n_dims)),
        modes=tuple(RobotMode(mode_of_action(a), f"a{a}") for a in range(n_actions)),
        initial_mode=mode_of_action(0),
        bandwidth=tuple(bandwidth),
        measurement_std=tuple(measurement_std),
    )


def gym_env_id(spec: RobotSpec | str) -> str | None:
    """The env id of a Gymnasium robot's description (``gym_spec``) or of its name, None for any other robot."""
    name = spec if isinstance(spec, str) else spec.name
    return name[len(GYM_PREFIX):] if name.startswith(GYM_PREFIX) else None


#: the descriptions mimic ships, by name
SHIPPED: dict[str, RobotSpec] = {spec.name: spec for spec in (HEXAPOD, PIPE)}


def check_robot_name(name: str) -> str:
    """``name`` when a plant can simulate it: a shipped description's name or ``gym:<env id>``; else ValueError
    listing them."""
    if name not in SHIPPED and not (isinstance(name, str) and name.startswith(GYM_PREFIX) and len(name) > len(GYM_PREFIX)):
        raise ValueError(f"expected one of {sorted(SHIPPED)} or {GYM_PREFIX}<env id>, got {name!r}")
    return name


def spec_named(name: str) -> RobotSpec:
    """The shipped description called ``name``; ValueError listing the names otherwise."""
    if name not in SHIPPED:
        raise ValueError(f"unknown robot {name!r}; expected one of {sorted(SHIPPED)}")
    return SHIPPED[name]

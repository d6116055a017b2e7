"""Message schemas of the mimic bus and their msgpack codec.

    from shared import messages as msg
    data = msg.encode(msg.Pose(robot="hex1", episode="5f0c9a1e-2", seq=3, stamp=12.5, x=0.1, y=0.2, theta=0.0,
                               measured_seq=3, height="high", mode=1, source=msg.CommandSource.OPERATOR))
    pose = msg.decode(data, msg.Pose)        # raises msg.MessageError (a ValueError) on any bad input
    msg.encoding_of(msg.Pose)                # 'application/msgpack;Pose/v3', the Zenoh encoding string
    msg.json_schema(msg.Pose)                # JSON Schema of the JSON form (MCAP channel schema)
    text = msg.to_json(pose); msg.from_json(text, msg.Pose)   # the same map as JSON (recordings, the live view)

Each message is declared once: a keyword-only dataclass whose every field names its ``Check`` (``checked(...)``),
the one place that says what the field may hold. Validation, the wire map, the JSON form and the JSON Schema are
all derived from those checks; a rule across fields (a pose's measurement is all there or all absent) is the
message's ``check_together``. Event kinds and command sources are ``StrEnum``s: they travel as their strings.

Every message travels as one msgpack map holding its fields plus ``_schema`` (the class name) and ``_v`` (the
schema version, the class's ``VERSION``); its JSON form (recordings) is the same map as Foxglove's JSON-Schema
parser takes it: mode keys as strings, None fields left out, particles as {"x", "y", "theta"} objects. ``decode``
trusts nothing: it caps the size, checks the schema name and version, the exact field set, each field's type,
finiteness and range, and reports the first problem in one ``MessageError``. Older versions are still read
(recordings outlive the code that wrote them): a class's ``UPGRADES`` says how a map of each older version
becomes one of the next (fields renamed, fields added with the value their absence meant).

Episodes (the protocol every service follows, shared/episodes.py tracks it): the plant names each episode with
an id that no other plant process, and no earlier episode of its own, can have (``<instance>-<reset counter>``,
the instance a random token drawn at start-up). Every ``Pose`` and ``Event`` carries that id, poses are numbered
within their episode (``seq`` 0 is the reset pose), and every ``ModeCommand`` names the episode and the pose it
answers; the plant executes a command only if it answers its current pose of its current episode.
"""

from __future__ import annotations

import dataclasses
import enum
import functools
import json
import math
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar, TypeVar

import msgpack
import numpy as np

from shared.gait import HEIGHTS, MODE_NAMES
from shared.keys import ID_PATTERN, robot_of, validate_id, validate_robot
from shared.robot import MAX_DIMS, RobotSpec

#: bytes; a bus message is a few hundred bytes, anything near this is hostile
MAX_MESSAGE_BYTES = 64 * 1024
#: mode codes of the hexapod gaits (HS=1, HR=2, HF=3, LS=4, LF=5, LR=6) and the HELP request (-1)
MODE_CODES = frozenset(MODE_NAMES)


class CommandSource(enum.StrEnum):
    """Who issued a command: a human or scripted operator (teleop) or an imitation policy."""

    OPERATOR = "operator"
    POLICY = "policy"


class EventKind(enum.StrEnum):
    """What the plant reports about an episode: its start, its outcome, a watchdog stop or an operator takeover."""

    RESET = "reset"
    GOAL = "goal"
    COLLISION = "collision"
    HELP = "help"
    TIMEOUT = "timeout"
    WATCHDOG = "watchdog"
    TAKEOVER = "takeover"


COMMAND_SOURCES = tuple(CommandSource)
#: the event kinds that end an episode (the plant's outcome events), in the order of a results table: goal,
#: collision and help terminate it, timeout truncates it
_OUTCOME_KINDS = (EventKind.GOAL, EventKind.COLLISION, EventKind.HELP, EventKind.TIMEOUT)
TERMINAL_EVENT_KINDS = frozenset(_OUTCOME_KINDS)
#: the outcomes by name (plain text: the columns and rows of results tables)
OUTCOMES = tuple(map(str, _OUTCOME_KINDS))
#: each outcome's column in a results table (Table 1: a goal is a "success")
OUTCOME_COLUMNS = {outcome: "success" if outcome == EventKind.GOAL else outcome for outcome in OUTCOMES}
#: the outcomes of a Gymnasium plant's episode (services/plant/gym.py), each its own column: it terminated at or
#: above the success return, terminated below it (failed by acting), called for help, was truncated
GYM_OUTCOMES = ("success", "failure", "help", "timeout")
EVENT_KINDS = tuple(EventKind)
MAX_DETAIL_ITEMS = 32
#: a belief carries at most this many particles (x, y, θ): a bounded cloud to draw, not the filter's state
MAX_BELIEF_PARTICLES = 256
MAX_TEXT = 256
#: how deep a course layout nests (course -> walls -> wall -> points -> point -> coordinate)
MAX_PLAIN_DEPTH = 5
_SCHEMA_FIELD = "_schema"
_VERSION_FIELD = "_v"
#: the keys of one particle in the JSON form
_POINT_KEYS = ("x", "y", "theta")


class MessageError(ValueError):
    """A payload that is not a valid message of the expected schema; the text says what was wrong."""


# ---------------------------------------------------------------------------------------------- field checks


def _float(name: str, value: Any, *, low: float = -math.inf, high: float = math.inf) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise MessageError(f"{name} must be a number, got {type(value).__name__}")
    value = float(value)
    if not math.isfinite(value):
        raise MessageError(f"{name} must be finite, got {value}")
    if not low <= value <= high:
        raise MessageError(f"{name} must be in [{low}, {high}], got {value}")
    return value


def _int(name: str, value: Any, *, low: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise MessageError(f"{name} must be an int, got {type(value).__name__}")
    if low is not None and value < low:
        raise MessageError(f"{name} must be >= {low}, got {value}")
    if abs(value) >= 2**63:
        raise MessageError(f"{name} must fit in 64 bits, got {value}")
    return value


def _text(name: str, value: Any, *, choices: tuple[str, ...] | None = None) -> str:
    if not isinstance(value, str):
        raise MessageError(f"{name} must be a str, got {type(value).__name__}")
    if len(value) > MAX_TEXT:
        raise MessageError(f"{name} must be at most {MAX_TEXT} characters, got {len(value)}")
    if choices is not None and value not in choices:
        raise MessageError(f"{name} must be one of {list(choices)}, got {value!r}")
    return value


def _mode(name: str, value: Any) -> int:
    value = _int(name, value)
    if value not in MODE_CODES:
        raise MessageError(f"{name} must be one of {sorted(MODE_CODES)}, got {value}")
    return value


def _vector(name: str, value: Any, length: int, *, low: float = -math.inf) -> tuple[float, ...]:
    if not isinstance(value, (list, tuple)):
        raise MessageError(f"{name} must be a list of {length} numbers, got {type(value).__name__}")
    if len(value) != length:
        raise MessageError(f"{name} must have {length} numbers, got {len(value)}")
    return tuple(_float(f"{name}[{i}]", item, low=low) for i, item in enumerate(value))


def _numbers(name: str, value: Any, limit: int) -> tuple[float, ...]:
    """1 to ``limit`` finite numbers, checked as one array (a state vector of up to ``MAX_STATE_DIMS`` entries)."""
    if not isinstance(value, (list, tuple)) or not 0 < len(value) <= limit:
        raise MessageError(f"{name} must be a list of 1 to {limit} numbers")
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
        raise MessageError(f"{name} must hold numbers only")
    array = np.array(value, dtype=float)
    bad = np.flatnonzero(~np.isfinite(array))
    if bad.size:
        raise MessageError(f"{name}[{bad[0]}] must be finite, got {value[bad[0]]}")
    return tuple(array.tolist())


def _points(name: str, value: Any, limit: int) -> tuple[tuple[float, float, float], ...]:
    """At most ``limit`` finite (x, y, θ) triples, checked as one array: a belief carries hundreds."""
    if not isinstance(value, (list, tuple)) or len(value) > limit:
        raise MessageError(f"{name} must be a list of at most {limit} (x, y, theta)")
    if not all(isinstance(point, (list, tuple)) and len(point) == 3 for point in value):
        raise MessageError(f"{name} must hold (x, y, theta) triples only")
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for point in value for v in point):
        raise MessageError(f"{name} must hold numbers only")
    array = np.array(value, dtype=float).reshape(-1, 3)
    bad = np.flatnonzero(~np.isfinite(array).all(axis=1))
    if bad.size:
        raise MessageError(f"{name}[{bad[0]}] must be finite, got {value[bad[0]]}")
    return tuple(map(tuple, array.tolist()))


def _detail(name: str, value: Any) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise MessageError(f"{name} must be a map, got {type(value).__name__}")
    if len(value) > MAX_DETAIL_ITEMS:
        raise MessageError(f"{name} must have at most {MAX_DETAIL_ITEMS} entries, got {len(value)}")
    clean: dict[str, Any] = {}
    for key, item in value.items():
        key = _text(f"{name} key", key)
        if item is None or isinstance(item, (bool, str)):
            clean[key] = _text(f"{name}[{key!r}]", item) if isinstance(item, str) else item
        elif isinstance(item, int):
            clean[key] = _int(f"{name}[{key!r}]", item)
        elif isinstance(item, float):
            clean[key] = _float(f"{name}[{key!r}]", item)
        else:
            raise MessageError(f"{name}[{key!r}] must be null, bool, int, float or str, got {type(item).__name__}")
    return clean


def _plain(name: str, value: Any, depth: int = 0) -> Any:
    """Nested maps (text keys) and lists of text, finite numbers and booleans, at most ``MAX_PLAIN_DEPTH`` deep."""
    if depth > MAX_PLAIN_DEPTH:
        raise MessageError(f"{name} is nested more than {MAX_PLAIN_DEPTH} levels deep")
    if isinstance(value, dict):
        return {_text(f"{name} key", key): _plain(f"{name}[{key!r}]", item, depth + 1) for key, item in value.items()}
    if isinstance(value, list):
        return [_plain(f"{name}[{i}]", item, depth + 1) for i, item in enumerate(value)]
    if isinstance(value, str):
        return _text(name, value)
    if isinstance(value, bool):
        return value
    if isinstance(value, (int, float)):
        return _float(name, value)
    raise MessageError(f"{name} must be a map, list, text, number or bool, got {type(value).__name__}")


# ---------------------------------------------------------------------------------------------- checks
# A field's Check validates a value, writes it on the wire (msgpack's types) and in the JSON form (what Foxglove's
# JSON-Schema parser takes: tests/unit/_foxglove_parser.py has its rules: one "type" per field and no "null",
# constants with their type, arrays of objects or of numbers only, every object with its "properties") and
# describes it in the JSON Schema of that form.


@dataclass(frozen=True, kw_only=True)
class Check(ABC):
    """What one field may hold; the base passes values through unchanged on the wire and in JSON."""

    description: str | None = None

    @abstractmethod
    def validate(self, name: str, value: Any) -> Any:
        """The clean value, or ``MessageError`` saying what is wrong with ``value``."""

    def to_wire(self, value: Any) -> Any:
        return value

    def to_json(self, wire: Any) -> Any:
        return wire

    def from_json(self, name: str, value: Any) -> Any:
        """The wire value of a JSON value; what it cannot undo is left for ``validate`` to refuse."""
        return value

    @abstractmethod
    def type_schema(self) -> dict[str, Any]:
        """The JSON Schema of the field's JSON form, without its description."""

    def schema(self) -> dict[str, Any]:
        schema = self.type_schema()
        return schema if self.description is None else {**schema, "description": self.description}


def _bounds(low: float, high: float) -> dict[str, float]:
    return {key: bound for key, bound in (("minimum", low), ("maximum", high)) if math.isfinite(bound)}


@dataclass(frozen=True, kw_only=True)
class Number(Check):
    """A finite number in [low, high]; an integer is read as its float."""

    low: float = -math.inf
    high: float = math.inf

    def validate(self, name, value):
        return _float(name, value, low=self.low, high=self.high)

    def type_schema(self):
        return {"type": "number", **_bounds(self.low, self.high)}


@dataclass(frozen=True, kw_only=True)
class Integer(Check):
    """A 64-bit integer, at least ``low`` when given."""

    low: int | None = None

    def validate(self, name, value):
        return _int(name, value, low=self.low)

    def type_schema(self):
        return {"type": "integer"} if self.low is None else {"type": "integer", "minimum": self.low}


@dataclass(frozen=True, kw_only=True)
class Flag(Check):
    """True or false, nothing that merely looks like one."""

    def validate(self, name, value):
        if not isinstance(value, bool):
            raise MessageError(f"{name} must be true or false, got {type(value).__name__}")
        return value

    def type_schema(self):
        return {"type": "boolean"}


@dataclass(frozen=True, kw_only=True)
class Text(Check):
    """At most ``MAX_TEXT`` characters."""

    def validate(self, name, value):
        return _text(name, value)

    def type_schema(self):
        return {"type": "string", "maxLength": MAX_TEXT}


@dataclass(frozen=True)
class Choice(Check):
    """One of ``choices``; a choice that is an enum member is what the message holds (the wire holds its text)."""

    choices: tuple[str, ...]

    def __post_init__(self) -> None:
        object.__setattr__(self, "_by_text", {str(choice): choice for choice in self.choices})

    def validate(self, name, value):
        if isinstance(value, str) and value in self._by_text:
            return self._by_text[value]
        return _text(name, value, choices=tuple(self._by_text))  # raises, saying why

    def to_wire(self, value):
        return str(value)

    def type_schema(self):
        return {"type": "string", "enum": [str(choice) for choice in self.choices]}


@dataclass(frozen=True)
class Identifier(Check):
    """A robot, episode or model id (shared/keys.py): a safe key chunk."""

    what: str

    def validate(self, name, value):
        try:
            return validate_robot(value) if self.what == "robot id" else validate_id(value, self.what)
        except ValueError as error:
            raise MessageError(f"{name}: {error}") from None

    def type_schema(self):
        return {"type": "string", "pattern": ID_PATTERN}


@dataclass(frozen=True, kw_only=True)
class Mode(Check):
    """A mode code of ``MODE_CODES``."""

    def validate(self, name, value):
        return _mode(name, value)

    def type_schema(self):
        return {"type": "integer", "enum": sorted(MODE_CODES)}


@dataclass(frozen=True)
class Vector(Check):
    """``length`` finite numbers, each at least ``low``; a tuple in the message, a list on the wire."""

    length: int
    low: float = -math.inf

    def validate(self, name, value):
        return _vector(name, value, self.length, low=self.low)

    def to_wire(self, value):
        return list(value)

    def type_schema(self):
        return {"type": "array", "items": {"type": "number", **_bounds(self.low, math.inf)},
                "minItems": self.length, "maxItems": self.length}


@dataclass(frozen=True)
class Numbers(Check):
    """1 to ``limit`` finite numbers of any count (a state vector); a tuple in the message, a flat numeric array on
    the wire and in JSON."""

    limit: int

    def validate(self, name, value):
        return _numbers(name, value, self.limit)

    def to_wire(self, value):
        return list(value)

    def type_schema(self):
        return {"type": "array", "items": {"type": "number"}, "minItems": 1, "maxItems": self.limit}


@dataclass(frozen=True)
class Points(Check):
    """At most ``limit`` (x, y, θ) triples: lists on the wire, ``{"x", "y", "theta"}`` objects in JSON (Foxglove's
    parser takes no arrays of arrays)."""

    limit: int

    def validate(self, name, value):
        return _points(name, value, self.limit)

    def to_wire(self, value):
        return [list(point) for point in value]

    def to_json(self, wire):
        return [dict(zip(_POINT_KEYS, point)) for point in wire]

    def from_json(self, name, value):
        if not isinstance(value, list):
            return value
        return [_point_of_json(f"{name}[{i}]", point) for i, point in enumerate(value)]

    def type_schema(self):
        return {"type": "array", "maxItems": self.limit,
                "items": {"type": "object", "properties": dict.fromkeys(_POINT_KEYS, {"type": "number"}),
                          "required": list(_POINT_KEYS), "additionalProperties": False}}


@dataclass(frozen=True, kw_only=True)
class ModeProbabilities(Check):
    """A non-empty map mode code -> probability summing to 1; integer keys on the wire, their decimal text in
    JSON (its only key type)."""

    def validate(self, name, value):
        if not isinstance(value, dict) or not value:
            raise MessageError(f"{name} must be a non-empty map mode -> probability")
        clean = {_mode(f"{name} key", mode): _float(f"{name}[{mode}]", p, low=0.0, high=1.0)
                 for mode, p in value.items()}
        total = sum(clean.values())
        if abs(total - 1.0) > 1e-3:
            raise MessageError(f"{name} must sum to 1 (within 1e-3), got {total}")
        return clean

    def to_json(self, wire):
        return {str(mode): p for mode, p in wire.items()}

    def from_json(self, name, value):
        return {_mode_key(name, key): p for key, p in value.items()} if isinstance(value, dict) else value

    def type_schema(self):
        return {"type": "object", "properties": {str(mode): {"type": "number", "minimum": 0, "maximum": 1}
                                                 for mode in sorted(MODE_CODES)},
                "additionalProperties": False}


@dataclass(frozen=True, kw_only=True)
class Detail(Check):
    """A flat map: at most ``MAX_DETAIL_ITEMS`` text keys, each value null, a boolean, a number or text."""

    def validate(self, name, value):
        return _detail(name, value)

    def type_schema(self):
        return {"type": "object", "properties": {}, "maxProperties": MAX_DETAIL_ITEMS,
                "additionalProperties": {"type": ["null", "boolean", "integer", "number", "string"]}}


@dataclass(frozen=True, kw_only=True)
class Layout(Check):
    """A map of nested maps and lists of text, finite numbers and booleans (``MAX_PLAIN_DEPTH`` deep at most)."""

    def validate(self, name, value):
        if not isinstance(value, dict):
            raise MessageError(f"{name} must be a map, got {type(value).__name__}")
        return _plain(name, value)

    def type_schema(self):
        return {"type": "object", "properties": {}}


@dataclass(frozen=True, kw_only=True)
class RobotDescription(Check):
    """A robot's description (shared/robot.py ``RobotSpec.to_dict``), checked and made canonical by
    ``RobotSpec.from_dict``."""

    def validate(self, name, value):
        try:
            return RobotSpec.from_dict(value).to_dict()
        except (ValueError, TypeError) as error:
            raise MessageError(f"{name}: {error}") from None

    def type_schema(self):
        return {"type": "object", "properties": {}}


@dataclass(frozen=True)
class Nested(Check):
    """A whole message of another schema (without its own ``_schema`` and ``_v``)."""

    message_type: type

    def validate(self, name, value):
        if isinstance(value, dict):
            return _from_fields(self.message_type, name, value)
        if isinstance(value, self.message_type):
            return value.validated()
        raise MessageError(f"{name} must be a {self.message_type.__name__} map, got {type(value).__name__}")

    def to_wire(self, value):
        return _wire(value)

    def to_json(self, wire):
        return _json_form(self.message_type, wire)

    def from_json(self, name, value):
        return _wire_of_json(self.message_type, value) if isinstance(value, dict) else value

    def type_schema(self):
        return {"type": "object", "properties": _properties(self.message_type),
                "required": _required(self.message_type)}


@dataclass(frozen=True)
class Optional(Check):
    """``check``'s values or None; nil on the wire, left out of the JSON form (Foxglove's parser takes no null)."""

    check: Check

    def validate(self, name, value):
        return None if value is None else self.check.validate(name, value)

    def to_wire(self, value):
        return None if value is None else self.check.to_wire(value)

    def to_json(self, wire):
        return self.check.to_json(wire)

    def from_json(self, name, value):
        return None if value is None else self.check.from_json(name, value)

    def type_schema(self):
        return self.check.schema()


def checked(check: Check, **default: Any) -> Any:
    """A message field validated, encoded and described by ``check``; ``default=`` / ``default_factory=``
    as for ``dataclasses.field``."""
    return dataclasses.field(metadata={"check": check}, **default)


ROBOT = Identifier("robot id")
EPISODE = Identifier("episode id")
SEQ = Integer(low=0)
STAMP = Number(low=0)
TRIPLE = Vector(3)
MODE = Mode()
TEXT = Text()


@dataclass(frozen=True)
class Upgrade:
    """How a wire map of one version becomes one of the next: fields renamed (old name -> new name) and fields
    added (name -> the wire value their absence meant)."""

    renamed: dict[str, str] = dataclasses.field(default_factory=dict)
    added: dict[str, Any] = dataclasses.field(default_factory=dict)


class BusMessage:
    """What every schema has: its wire version, how older versions are read, and its validation."""

    #: the wire version; bump it when the fields change, and say in ``UPGRADES`` how the previous one reads
    VERSION: ClassVar[int] = 1
    #: older version -> how its wire map becomes one of the version after it
    UPGRADES: ClassVar[dict[int, Upgrade]] = {}

    def validated(self):
        """A copy with every field checked and cleaned (floats from integers, tuples, enum members)."""
        return _validated(type(self), functools.partial(getattr, self))

    def check_together(self) -> None:
        """Rules across fields of the checked message (none by default); ``MessageError`` when one fails."""


# ---------------------------------------------------------------------------------------------- schemas


@dataclass(frozen=True, kw_only=True)
class Pose(BusMessage):
    """The robot's status after a step: its motion-capture pose, the gait height ("high"/"low") its body stands
    at, and the mode it executed to get there (-1: it stopped to call for help) and who commanded it; at ``seq``
    0, the reset pose, the mode it stands in and ``source`` "". The plant re-publishes its latest pose at a fixed
    rate with the same ``seq``.

    The measurement may be missing (the markers occluded, a frame dropped): then ``x``, ``y``, ``theta`` and
    ``measured_seq`` are all None — the step happened, its pose is unknown. A late measurement (latency) has
    ``measured_seq`` < ``seq``: it is the pose the robot had at step ``measured_seq``.

    ``state`` carries the whole measured state of a robot whose state has more dimensions than a pose's three
    (a Gymnasium env's observation; ``RobotSpec.pose_fields`` says when); then ``x``, ``y`` and ``theta`` repeat its
    first three entries. It is None otherwise (the hexapod, the pipe robot, no measurement) and in version 2
    messages, which had no such field."""

    VERSION: ClassVar[int] = 3
    UPGRADES: ClassVar[dict[int, Upgrade]] = {2: Upgrade(added={"state": None})}

    robot: str = checked(ROBOT)
    episode: str = checked(EPISODE)
    seq: int = checked(SEQ)
    stamp: float = checked(STAMP)
    x: float | None = checked(Optional(Number(), description="absent when the step has no measurement (as are y, "
                                                             "theta and measured_seq)"))
    y: float | None = checked(Optional(Number()))
    theta: float | None = checked(Optional(Number()))
    measured_seq: int | None = checked(Optional(SEQ))
    height: str = checked(Choice(HEIGHTS))
    mode: int = checked(MODE)
    source: CommandSource | str = checked(Choice(("", *CommandSource)))
    state: tuple[float, ...] | None = checked(Optional(Numbers(MAX_DIMS, description="the whole measured state "
                                                               "when it has more than x, y, theta (absent "
                                                               "otherwise)")), default=None)

    @property
    def measured(self) -> bool:
        return self.measured_seq is not None

    @property
    def measurement(self) -> tuple[float, float, float] | None:
        """(x, y, θ) of the measurement, or None when this step has none."""
        return None if self.measured_seq is None else (self.x, self.y, self.theta)

    def check_together(self) -> None:
        measured = [name for name in ("x", "y", "theta", "measured_seq") if getattr(self, name) is not None]
        if measured and len(measured) < 4:
            raise MessageError(f"x, y, theta and measured_seq are all set or all null (no measurement), got {measured}")
        if measured and self.measured_seq > self.seq:
            raise MessageError(f"measured_seq ({self.measured_seq}) cannot come after seq ({self.seq})")
        if self.state is not None:
            if not measured:
                raise MessageError("state is a measurement: a pose without one (x, y, theta null) carries no state")
            first = tuple(self.state[:3]) + (0.0,) * (3 - len(self.state[:3]))
            if (self.x, self.y, self.theta) != first:
                raise MessageError(f"x, y, theta repeat the state's first three entries {list(first)}, got "
                                   f"{[self.x, self.y, self.theta]}")


@dataclass(frozen=True, kw_only=True)
class ModeCommand(BusMessage):
    """One mode (gait) command answering pose ``pose_seq`` of ``episode``; the plant executes one gait step per
    command, and only for the pose it is standing at. ``seq`` numbers the issuer's commands."""

    VERSION: ClassVar[int] = 2

    robot: str = checked(ROBOT)
    episode: str = checked(EPISODE)
    pose_seq: int = checked(SEQ)
    seq: int = checked(SEQ)
    stamp: float = checked(STAMP)
    mode: int = checked(MODE)
    source: CommandSource = checked(Choice(COMMAND_SOURCES))


@dataclass(frozen=True, kw_only=True)
class Event(BusMessage):
    """Something the plant reports about ``episode``: its start (``reset``), its end, or a watchdog stop. A reset
    event names the robot the episode runs (``robot_spec``, ``RobotSpec.to_dict``'s form, shared/robot.py); other
    events, and reset events of version 2, carry None (version 2: the hexapod)."""

    VERSION: ClassVar[int] = 3
    UPGRADES: ClassVar[dict[int, Upgrade]] = {2: Upgrade(added={"robot_spec": None})}

    robot: str = checked(ROBOT)
    episode: str = checked(EPISODE)
    seq: int = checked(SEQ)
    stamp: float = checked(STAMP)
    kind: EventKind = checked(Choice(EVENT_KINDS))
    detail: dict[str, Any] = checked(Detail(description="free-form: text keys, each value null, a boolean, a "
                                                        "number or text"), default_factory=dict)
    robot_spec: dict[str, Any] | None = checked(Optional(RobotDescription(
        description="a reset event's robot: shared.robot.RobotSpec.to_dict (absent on other events)")), default=None)


@dataclass(frozen=True, kw_only=True)
class ResetRequest(BusMessage):
    """Query payload of ``plant/reset``: course name, optional start ``(x, y, theta)``, optional seed, and whether
    the episode is supervised (a policy's call for help hands the robot to the operator instead of ending it)."""

    VERSION: ClassVar[int] = 2

    course: str = checked(TEXT)
    start: tuple[float, float, float] | None = checked(
        Optional(TRIPLE, description="(x, y, theta); absent: the course's start region draws one"), default=None)
    seed: int | None = checked(Optional(SEQ, description="absent when none was given"), default=None)
    supervised: bool = checked(Flag(), default=False)


@dataclass(frozen=True, kw_only=True)
class ResetReply(BusMessage):
    """Answer of ``plant/reset``: the episode's initial measured pose. Version 3 nests the version 3 pose (its
    ``state``); a version 2 reply, a live answer never recorded, is refused."""

    VERSION: ClassVar[int] = 3

    course: str = checked(TEXT)
    seed: int | None = checked(Optional(SEQ, description="absent when none was given"))
    pose: Pose = checked(Nested(Pose))


@dataclass(frozen=True, kw_only=True)
class Belief(BusMessage):
    """The policy's belief when it answered pose ``pose_seq`` of ``episode``: next-mode probabilities, the likeliest
    mode, the pose estimate (particle mean) and its spread, the model the policy ran and, for a particle filter, a
    sample of its particles (x, y, θ) to draw; empty for the baselines and in version 3 messages. Version 5 named
    ``likeliest_mode`` what versions 3 and 4 called ``majority``."""

    VERSION: ClassVar[int] = 5
    UPGRADES: ClassVar[dict[int, Upgrade]] = {3: Upgrade(added={"particles": []}),
                                              4: Upgrade(renamed={"majority": "likeliest_mode"})}

    robot: str = checked(ROBOT)
    episode: str = checked(EPISODE)
    pose_seq: int = checked(SEQ)
    seq: int = checked(SEQ)
    stamp: float = checked(STAMP)
    mode_probabilities: dict[int, float] = checked(ModeProbabilities(
        description="mode code -> probability (integer keys in msgpack, their decimal text in JSON)"))
    likeliest_mode: int = checked(MODE)
    mean: tuple[float, float, float] = checked(TRIPLE)
    spread: tuple[float, float, float] = checked(Vector(3, low=0))
    model_id: str = checked(TEXT)
    particles: tuple[tuple[float, float, float], ...] = checked(
        Points(MAX_BELIEF_PARTICLES, description="[x, y, theta] triples in msgpack, these objects in JSON"),
        default=())


@dataclass(frozen=True, kw_only=True)
class ModelAnnouncement(BusMessage):
    """A trained model is available under ``mimic/models/<model_id>``."""

    model_id: str = checked(Identifier("model id"))
    created: float = checked(STAMP)
    schema: str = checked(TEXT)
    size: int = checked(Integer(low=0))


@dataclass(frozen=True, kw_only=True)
class CourseMap(BusMessage):
    """Answer of ``plant/course``: the map of the course the plant's episode runs on, as ``Course.to_dict`` writes
    it (walls, obstacles, start, goal, route; shared/course.py), for a policy's step guard (shared/guard.py).
    Only its form is checked here; ``Course.from_dict(layout)`` checks the course itself."""

    robot: str = checked(ROBOT)
    course: str = checked(TEXT)
    layout: dict[str, Any] = checked(Layout(description="the course as shared.course.Course.to_dict writes it"))


SCHEMAS: dict[str, type] = {
    cls.__name__: cls
    for cls in (Pose, ModeCommand, Event, ResetRequest, ResetReply, Belief, ModelAnnouncement, CourseMap)
}
#: wire version of every schema (each class's ``VERSION``)
VERSIONS: dict[str, int] = {name: cls.VERSION for name, cls in SCHEMAS.items()}
#: each schema's field checks, in field order
_CHECKS: dict[type, tuple[tuple[str, Check], ...]] = {
    cls: tuple((field.name, field.metadata["check"]) for field in dataclasses.fields(cls)) for cls in SCHEMAS.values()
}
#: each schema's field checks by field name, and its optional fields (``Optional`` checks)
_CHECK_OF: dict[type, dict[str, Check]] = {cls: dict(checks) for cls, checks in _CHECKS.items()}
_OPTIONAL: dict[type, frozenset[str]] = {
    cls: frozenset(name for name, check in checks if isinstance(check, Optional)) for cls, checks in _CHECKS.items()
}
#: each schema's fields whose JSON form is not their wire form, with their checks
_JSON_CONVERTED: dict[type, tuple[tuple[str, Check], ...]] = {
    cls: tuple((name, check) for name, check in checks
               if type(check.check if isinstance(check, Optional) else check).to_json is not Check.to_json)
    for cls, checks in _CHECKS.items()
}
#: fields a message's JSON form leaves out when they are None (the msgpack wire map holds them as nil)
JSON_OMITTED_WHEN_NONE: dict[str, tuple[str, ...]] = {
    name: tuple(field for field, _ in _CHECKS[cls] if field in _OPTIONAL[cls]) for name, cls in SCHEMAS.items()
    if _OPTIONAL[cls]
}

Message = TypeVar("Message")


# ---------------------------------------------------------------------------------------------- codec


def _validated(message_type: type[Message], value_of: Callable[[str], Any]) -> Message:
    """The message of ``message_type`` whose fields are ``value_of(field name)``, each checked by its ``Check``."""
    message = message_type(**{name: check.validate(name, value_of(name)) for name, check in _CHECKS[message_type]})
    message.check_together()  # type: ignore[attr-defined]
    return message


def _wire(message: Any) -> dict[str, Any]:
    return {name: check.to_wire(getattr(message, name)) for name, check in _CHECKS[type(message)]}


def encode(message: Any) -> bytes:
    """Validate ``message`` and pack it with its schema name and version; ``MessageError`` if invalid."""
    return msgpack.packb(_tagged_wire(message), use_bin_type=True)


def _tagged_wire(message: Any) -> dict[str, Any]:
    """The validated message's wire map with its schema name and version."""
    name = type(message).__name__
    if SCHEMAS.get(name) is not type(message):
        raise MessageError(f"cannot encode {name}: expected one of {sorted(SCHEMAS)}")
    wire = _wire(message.validated())
    wire[_SCHEMA_FIELD] = name
    wire[_VERSION_FIELD] = VERSIONS[name]
    return wire


def _from_fields(expected_type: type[Message], name: str, fields: dict[str, Any]) -> Message:
    names = {field for field, _ in _CHECKS[expected_type]}
    present = set(fields)
    if present != names:
        missing, extra = sorted(names - present), sorted(present - names)
        raise MessageError(
            f"{name}: fields differ from {expected_type.__name__}: missing {missing}, unexpected {extra}"
        )
    return _validated(expected_type, fields.__getitem__)


def _expected_name(expected_type: Any) -> str:
    name = getattr(expected_type, "__name__", repr(expected_type))
    if SCHEMAS.get(name) is not expected_type:
        raise MessageError(f"cannot decode into {name}: expected one of {sorted(SCHEMAS)}")
    return name


def decode(data: bytes | bytearray | memoryview, expected_type: type[Message]) -> Message:
    """Unpack and validate one message of ``expected_type``; any problem raises ``MessageError``."""
    _expected_name(expected_type)
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise MessageError(f"payload must be bytes, got {type(data).__name__}")
    if len(data) > MAX_MESSAGE_BYTES:
        raise MessageError(f"payload of {len(data)} bytes exceeds the {MAX_MESSAGE_BYTES}-byte cap")
    try:
        wire = msgpack.unpackb(bytes(data), raw=False, strict_map_key=False, use_list=True)
    except Exception as error:  # msgpack raises many types (ExtraData, FormatError, ValueError, ...)
        raise MessageError(f"payload is not one msgpack object: {type(error).__name__}: {error}") from None
    if not isinstance(wire, dict):
        raise MessageError(f"payload must be a msgpack map, got {type(wire).__name__}")
    return _from_wire(wire, expected_type)


def decode_on(key: str, data: bytes | bytearray | memoryview, expected_type: type[Message]) -> Message:
    """Decode a per-robot message received on ``key`` and check that its robot is the key's."""
    message = decode(data, expected_type)
    try:
        robot = robot_of(key)
    except ValueError as error:
        raise MessageError(str(error)) from None
    if message.robot != robot:
        raise MessageError(f"robot {message.robot!r} does not match key {key!r}")
    return message


def _upgraded(expected_type: type, wire: dict[str, Any]) -> dict[str, Any]:
    """The fields of a tagged map (msgpack or JSON) as the current version names them; older versions upgraded
    step by step (``UPGRADES``), unknown ones refused."""
    name = expected_type.__name__
    schema = wire.pop(_SCHEMA_FIELD, None)
    version = wire.pop(_VERSION_FIELD, None)
    if schema != name:
        raise MessageError(f"schema must be {name!r}, got {schema!r}")
    current = expected_type.VERSION
    if version == current and not isinstance(version, bool):
        return wire
    if (isinstance(version, bool) or not isinstance(version, int) or version > current
            or any(step not in expected_type.UPGRADES for step in range(version, current))):
        raise MessageError(f"{name} version must be {current}, got {version!r}")
    for step in range(version, current):
        upgrade = expected_type.UPGRADES[step]
        foreign = sorted((upgrade.added.keys() | set(upgrade.renamed.values())) & wire.keys())
        if foreign:
            raise MessageError(f"{name} version {step} has no field {foreign}")
        wire = {upgrade.renamed.get(field, field): value for field, value in wire.items()} | upgrade.added
    return wire


def _from_wire(wire: dict, expected_type: type[Message], *, json_form: bool = False) -> Message:
    """Validate one unpacked tagged map (msgpack, or JSON with ``json_form``) as a message of ``expected_type``."""
    name = expected_type.__name__
    fields = _upgraded(expected_type, wire)
    try:
        if json_form:
            fields = _wire_of_json(expected_type, fields)
        return _from_fields(expected_type, name, fields)
    except MessageError:
        raise
    except (TypeError, ValueError, OverflowError) as error:
        raise MessageError(f"{name}: {error}") from None


def to_json(message: Any) -> str:
    """The message's JSON form as text (the wire map as Foxglove's JSON-Schema parser takes it: see the
    ``Check`` classes and ``json_schema``); validated first."""
    return json.dumps(_json_form(type(message), _tagged_wire(message)), separators=(",", ":"), allow_nan=False)


def _json_form(message_type: type, wire: dict[str, Any]) -> dict[str, Any]:
    """A wire map in its JSON form: None fields left out, the fields whose check converts them converted."""
    optional = _OPTIONAL[message_type]
    form = {name: value for name, value in wire.items() if not (value is None and name in optional)}
    for name, check in _JSON_CONVERTED[message_type]:
        if name in form:
            form[name] = check.to_json(form[name])
    return form


def from_json(text: str | bytes, expected_type: type[Message]) -> Message:
    """Parse and validate the JSON form of one message, as ``to_json`` writes it or as it was written before (None
    fields as null, particles as [x, y, theta]); any problem raises ``MessageError``."""
    name = _expected_name(expected_type)
    if len(text) > MAX_MESSAGE_BYTES:
        raise MessageError(f"payload of {len(text)} bytes exceeds the {MAX_MESSAGE_BYTES}-byte cap")
    try:
        wire = json.loads(text, parse_constant=_no_constant)
    except (ValueError, RecursionError) as error:
        raise MessageError(f"payload is not one JSON object: {error}") from None
    if not isinstance(wire, dict):
        raise MessageError(f"payload must be a JSON object, got {type(wire).__name__}")
    return _from_wire(wire, SCHEMAS[name], json_form=True)


def _wire_of_json(message_type: type, fields: dict[str, Any]) -> dict[str, Any]:
    """The wire fields of a JSON form (``_json_form`` undone): absent optional fields as None, the rest as each
    check reads them; unknown fields are left for the field-set check to refuse."""
    checks = _CHECK_OF[message_type]
    omitted = dict.fromkeys(_OPTIONAL[message_type] - fields.keys())
    return omitted | {name: checks[name].from_json(name, value) if name in checks else value
                      for name, value in fields.items()}


def _point_of_json(name: str, point: Any) -> Any:
    """A particle's ``{"x", "y", "theta"}`` object as the (x, y, θ) triple of the wire map; a triple stays one."""
    if not isinstance(point, dict):
        return point
    if set(point) != set(_POINT_KEYS):
        raise MessageError(f"{name} must have the keys {list(_POINT_KEYS)}, got {sorted(point)}")
    return [point[key] for key in _POINT_KEYS]


def _no_constant(constant: str):
    raise ValueError(f"{constant} is not a number JSON allows")


def _mode_key(name: str, key: str) -> int:
    """A JSON object key naming a mode code ("-1", "4") as the int the message holds."""
    try:
        return int(key)
    except ValueError:
        raise MessageError(f"{name} key must be a mode code, got {key!r}") from None


def encoding_of(message_type: type) -> str:
    """Zenoh encoding string of a schema, e.g. ``application/msgpack;Pose/v3``."""
    name = message_type.__name__
    return f"application/msgpack;{name}/v{VERSIONS[name]}"


# ---------------------------------------------------------------------------------------------- JSON Schema


def _properties(message_type: type) -> dict[str, Any]:
    return {name: check.schema() for name, check in _CHECKS[message_type]}


def _required(message_type: type) -> list[str]:
    return sorted(name for name, _ in _CHECKS[message_type] if name not in _OPTIONAL[message_type])


def json_schema(message_type: type) -> dict[str, Any]:
    """JSON Schema (draft 2020-12) of a schema's JSON form (``to_json``), the MCAP channel schema."""
    name = message_type.__name__
    if SCHEMAS.get(name) is not message_type:
        raise ValueError(f"no JSON Schema for {name}: expected one of {sorted(SCHEMAS)}")
    properties = _properties(message_type)
    properties[_SCHEMA_FIELD] = {"type": "string", "const": name}
    properties[_VERSION_FIELD] = {"type": "integer", "const": VERSIONS[name]}
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": f"{name}/v{VERSIONS[name]}",
        "type": "object",
        "properties": properties,
        "required": sorted([*_required(message_type), _SCHEMA_FIELD, _VERSION_FIELD]),
        "additionalProperties": False,
    }

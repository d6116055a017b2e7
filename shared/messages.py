"""Message schemas of the mimic bus and their msgpack codec.

    from shared import messages as msg
    data = msg.encode(msg.Pose(robot="hex1", episode="5f0c9a1e-2", seq=3, stamp=12.5, x=0.1, y=0.2, theta=0.0,
                               measured_seq=3, height="high", mode=1, source="operator"))
    pose = msg.decode(data, msg.Pose)        # raises msg.MessageError (a ValueError) on any bad input
    msg.encoding_of(msg.Pose)                # 'application/msgpack;Pose/v1', the Zenoh encoding string
    msg.json_schema(msg.Pose)                # JSON Schema of the JSON form (MCAP channel schema)
    text = msg.to_json(pose); msg.from_json(text, msg.Pose)   # the same map as JSON (recordings, the live view)

Every message travels as one msgpack map holding its fields plus ``_schema`` (the class name) and ``_v`` (the
schema version); its JSON form (recordings) is the same map as Foxglove's JSON-Schema parser takes it: mode keys as
strings, None fields left out, particles as {"x", "y", "theta"} objects. ``decode`` trusts nothing: it caps the
size, checks the schema name and version, the exact field set, each field's type, finiteness and range, and
reports the first problem in one ``MessageError``.

Episodes (the protocol every service follows, shared/episodes.py tracks it): the plant names each episode with
an id that no other plant process, and no earlier episode of its own, can have (``<instance>-<reset counter>``,
the instance a random token drawn at start-up). Every ``Pose`` and ``Event`` carries that id, poses are numbered
within their episode (``seq`` 0 is the reset pose), and every ``ModeCommand`` names the episode and the pose it
answers; the plant executes a command only if it answers its current pose of its current episode.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass
from typing import Any, TypeVar

import msgpack
import numpy as np

from shared.gait import HEIGHTS, MODE_NAMES
from shared.keys import ID_PATTERN, robot_of, validate_id, validate_robot
from shared.robot import RobotSpec

#: bytes; a bus message is a few hundred bytes, anything near this is hostile
MAX_MESSAGE_BYTES = 64 * 1024
#: mode codes of the hexapod gaits (HS=1, HR=2, HF=3, LS=4, LF=5, LR=6) and the HELP request (-1)
MODE_CODES = frozenset(MODE_NAMES)
#: who issued a command: a human or scripted operator (teleop) or an imitation policy; "" = no command yet
COMMAND_SOURCES = ("operator", "policy")
#: how an episode ends (the plant's outcome events); goal, collision and help terminate it, timeout truncates it
OUTCOMES = ("goal", "collision", "help", "timeout")
#: each outcome's column in a results table (Table 1: a goal is a "success")
OUTCOME_COLUMNS = {outcome: "success" if outcome == "goal" else outcome for outcome in OUTCOMES}
#: the outcomes of a Gymnasium plant's episode (services/plant/gym.py), each its own column: it terminated at or
#: above the success return, terminated below it (failed by acting), called for help, was truncated
GYM_OUTCOMES = ("success", "failure", "help", "timeout")
EVENT_KINDS = ("reset", *OUTCOMES, "watchdog", "takeover")
#: outcomes that end a demonstration
TERMINAL_EVENT_KINDS = frozenset(OUTCOMES)
MAX_DETAIL_ITEMS = 32
#: a belief carries at most this many particles (x, y, θ): a bounded cloud to draw, not the filter's state
MAX_BELIEF_PARTICLES = 256
MAX_TEXT = 256
#: how deep a course layout nests (course -> walls -> wall -> points -> point -> coordinate)
MAX_PLAIN_DEPTH = 5
_SCHEMA_FIELD = "_schema"
_VERSION_FIELD = "_v"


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


def _robot(name: str, value: Any) -> str:
    try:
        return validate_robot(value)
    except ValueError as error:
        raise MessageError(f"{name}: {error}") from None


def _episode(name: str, value: Any) -> str:
    try:
        return validate_id(value, "episode id")
    except ValueError as error:
        raise MessageError(f"{name}: {error}") from None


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


def _robot_spec(name: str, value: Any) -> dict[str, Any]:
    """A robot description's map, checked and made canonical by ``RobotSpec.from_dict``."""
    try:
        return RobotSpec.from_dict(value).to_dict()
    except (ValueError, TypeError) as error:
        raise MessageError(f"{name}: {error}") from None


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


# ---------------------------------------------------------------------------------------------- schemas


@dataclass(frozen=True)
class Pose:
    """The robot's status after a step: its motion-capture pose, the gait height ("high"/"low") its body stands
    at, and the mode it executed to get there (-1: it stopped to call for help) and who commanded it; at ``seq``
    0, the reset pose, the mode it stands in and ``source`` "". The plant re-publishes its latest pose at a fixed
    rate with the same ``seq``.

    The measurement may be missing (the markers occluded, a frame dropped): then ``x``, ``y``, ``theta`` and
    ``measured_seq`` are all None — the step happened, its pose is unknown. A late measurement (latency) has
    ``measured_seq`` < ``seq``: it is the pose the robot had at step ``measured_seq``."""

    robot: str
    episode: str
    seq: int
    stamp: float
    x: float | None
    y: float | None
    theta: float | None
    measured_seq: int | None
    height: str
    mode: int
    source: str

    @property
    def measured(self) -> bool:
        return self.measured_seq is not None

    @property
    def measurement(self) -> tuple[float, float, float] | None:
        """(x, y, θ) of the measurement, or None when this step has none."""
        return None if self.measured_seq is None else (self.x, self.y, self.theta)

    def validated(self) -> Pose:
        seq = _int("seq", self.seq, low=0)
        measured = [name for name in ("x", "y", "theta", "measured_seq") if getattr(self, name) is not None]
        if measured and len(measured) < 4:
            raise MessageError(f"x, y, theta and measured_seq are all set or all null (no measurement), got {measured}")
        if measured:
            x, y, theta = _float("x", self.x), _float("y", self.y), _float("theta", self.theta)
            measured_seq = _int("measured_seq", self.measured_seq, low=0)
            if measured_seq > seq:
                raise MessageError(f"measured_seq ({measured_seq}) cannot come after seq ({seq})")
        else:
            x = y = theta = measured_seq = None
        return Pose(
            robot=_robot("robot", self.robot),
            episode=_episode("episode", self.episode),
            seq=seq,
            stamp=_float("stamp", self.stamp, low=0.0),
            x=x,
            y=y,
            theta=theta,
            measured_seq=measured_seq,
            height=_text("height", self.height, choices=HEIGHTS),
            mode=_mode("mode", self.mode),
            source=_text("source", self.source, choices=("", *COMMAND_SOURCES)),
        )


@dataclass(frozen=True)
class ModeCommand:
    """One mode (gait) command answering pose ``pose_seq`` of ``episode``; the plant executes one gait step per
    command, and only for the pose it is standing at. ``seq`` numbers the issuer's commands."""

    robot: str
    episode: str
    pose_seq: int
    seq: int
    stamp: float
    mode: int
    source: str

    def validated(self) -> ModeCommand:
        return ModeCommand(
            robot=_robot("robot", self.robot),
            episode=_episode("episode", self.episode),
            pose_seq=_int("pose_seq", self.pose_seq, low=0),
            seq=_int("seq", self.seq, low=0),
            stamp=_float("stamp", self.stamp, low=0.0),
            mode=_mode("mode", self.mode),
            source=_text("source", self.source, choices=COMMAND_SOURCES),
        )


@dataclass(frozen=True)
class Event:
    """Something the plant reports about ``episode``: its start (``reset``), its end, or a watchdog stop. A reset
    event names the robot the episode runs (``robot_spec``, ``RobotSpec.to_dict``'s form, shared/robot.py); other
    events, and reset events of version 2, carry None (version 2: the hexapod)."""

    robot: str
    episode: str
    seq: int
    stamp: float
    kind: str
    detail: dict[str, Any] = dataclasses.field(default_factory=dict)
    robot_spec: dict[str, Any] | None = None

    def validated(self) -> Event:
        return Event(
            robot=_robot("robot", self.robot),
            episode=_episode("episode", self.episode),
            seq=_int("seq", self.seq, low=0),
            stamp=_float("stamp", self.stamp, low=0.0),
            kind=_text("kind", self.kind, choices=EVENT_KINDS),
            detail=_detail("detail", self.detail),
            robot_spec=None if self.robot_spec is None else _robot_spec("robot_spec", self.robot_spec),
        )


@dataclass(frozen=True)
class ResetRequest:
    """Query payload of ``plant/reset``: course name, optional start ``(x, y, theta)``, optional seed, and whether
    the episode is supervised (a policy's call for help hands the robot to the operator instead of ending it)."""

    course: str
    start: tuple[float, float, float] | None = None
    seed: int | None = None
    supervised: bool = False

    def validated(self) -> ResetRequest:
        if not isinstance(self.supervised, bool):
            raise MessageError(f"supervised must be true or false, got {type(self.supervised).__name__}")
        return ResetRequest(
            course=_text("course", self.course),
            start=None if self.start is None else _vector("start", self.start, 3),
            seed=None if self.seed is None else _int("seed", self.seed, low=0),
            supervised=self.supervised,
        )


@dataclass(frozen=True)
class ResetReply:
    """Answer of ``plant/reset``: the episode's initial measured pose."""

    course: str
    seed: int | None
    pose: Pose

    def validated(self) -> ResetReply:
        if isinstance(self.pose, dict):
            pose = _nested(Pose, "pose", self.pose)
        elif isinstance(self.pose, Pose):
            pose = self.pose.validated()
        else:
            raise MessageError(f"pose must be a Pose map, got {type(self.pose).__name__}")
        return ResetReply(
            course=_text("course", self.course),
            seed=None if self.seed is None else _int("seed", self.seed, low=0),
            pose=pose,
        )


@dataclass(frozen=True)
class Belief:
    """The policy's belief when it answered pose ``pose_seq`` of ``episode``: next-mode probabilities, their
    argmax, the pose estimate (particle mean) and its spread, the model the policy ran and, for a particle
    filter, a sample of its particles (x, y, θ) to draw; empty for the baselines and in version 3 messages."""

    robot: str
    episode: str
    pose_seq: int
    seq: int
    stamp: float
    mode_probabilities: dict[int, float]
    majority: int
    mean: tuple[float, float, float]
    spread: tuple[float, float, float]
    model_id: str
    particles: tuple[tuple[float, float, float], ...] = ()

    def validated(self) -> Belief:
        probabilities = self.mode_probabilities
        if not isinstance(probabilities, dict) or not probabilities:
            raise MessageError("mode_probabilities must be a non-empty map mode -> probability")
        clean = {
            _mode("mode_probabilities key", mode): _float(f"mode_probabilities[{mode}]", p, low=0.0, high=1.0)
            for mode, p in probabilities.items()
        }
        total = sum(clean.values())
        if abs(total - 1.0) > 1e-3:
            raise MessageError(f"mode_probabilities must sum to 1 (within 1e-3), got {total}")
        return Belief(
            robot=_robot("robot", self.robot),
            episode=_episode("episode", self.episode),
            pose_seq=_int("pose_seq", self.pose_seq, low=0),
            seq=_int("seq", self.seq, low=0),
            stamp=_float("stamp", self.stamp, low=0.0),
            mode_probabilities=clean,
            majority=_mode("majority", self.majority),
            mean=_vector("mean", self.mean, 3),  # type: ignore[arg-type]
            spread=_vector("spread", self.spread, 3, low=0.0),  # type: ignore[arg-type]
            model_id=_text("model_id", self.model_id),
            particles=_points("particles", self.particles, MAX_BELIEF_PARTICLES),
        )


@dataclass(frozen=True)
class ModelAnnouncement:
    """A trained model is available under ``mimic/models/<model_id>``."""

    model_id: str
    created: float
    schema: str
    size: int

    def validated(self) -> ModelAnnouncement:
        try:
            model_id = validate_id(self.model_id, "model id")
        except ValueError as error:
            raise MessageError(str(error)) from None
        return ModelAnnouncement(
            model_id=model_id,
            created=_float("created", self.created, low=0.0),
            schema=_text("schema", self.schema),
            size=_int("size", self.size, low=0),
        )


@dataclass(frozen=True)
class CourseMap:
    """Answer of ``plant/course``: the map of the course the plant's episode runs on, as ``Course.to_dict`` writes
    it (walls, obstacles, start, goal, route; shared/course.py), for a policy's step guard (shared/guard.py).
    Only its form is checked here; ``Course.from_dict(layout)`` checks the course itself."""

    robot: str
    course: str
    layout: dict[str, Any]

    def validated(self) -> CourseMap:
        if not isinstance(self.layout, dict):
            raise MessageError(f"layout must be a map, got {type(self.layout).__name__}")
        return CourseMap(robot=_robot("robot", self.robot), course=_text("course", self.course),
                         layout=_plain("layout", self.layout))


SCHEMAS: dict[str, type] = {
    cls.__name__: cls
    for cls in (Pose, ModeCommand, Event, ResetRequest, ResetReply, Belief, ModelAnnouncement, CourseMap)
}
#: wire version of every schema; bump one when its fields change
VERSIONS: dict[str, int] = {name: 1 for name in SCHEMAS} | {"Pose": 2, "ModeCommand": 2, "Event": 3, "Belief": 4,
                                                             "ResetReply": 2, "ResetRequest": 2}
#: older versions still read (recordings outlive the code that wrote them): the fields they lack, with the value
#: they mean
OLDER_VERSIONS: dict[tuple[str, int], dict[str, Any]] = {("Belief", 3): {"particles": []},
                                                          ("Event", 2): {"robot_spec": None}}

Message = TypeVar("Message")


# ---------------------------------------------------------------------------------------------- codec


def _wire(message: Any) -> dict[str, Any]:
    fields = {}
    for field in dataclasses.fields(message):
        value = getattr(message, field.name)
        if dataclasses.is_dataclass(value):
            value = _wire(value)
        elif isinstance(value, tuple):
            value = [list(item) if isinstance(item, tuple) else item for item in value]
        fields[field.name] = value
    return fields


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


def _nested(expected_type: type[Message], name: str, fields: dict[str, Any]) -> Message:
    names = {field.name for field in dataclasses.fields(expected_type)}
    present = set(fields)
    if present != names:
        missing, extra = sorted(names - present), sorted(present - names)
        raise MessageError(
            f"{name}: fields differ from {expected_type.__name__}: missing {missing}, unexpected {extra}"
        )
    return expected_type(**fields).validated()  # type: ignore[attr-defined]


def decode(data: bytes | bytearray | memoryview, expected_type: type[Message]) -> Message:
    """Unpack and validate one message of ``expected_type``; any problem raises ``MessageError``."""
    name = getattr(expected_type, "__name__", repr(expected_type))
    if SCHEMAS.get(name) is not expected_type:
        raise MessageError(f"cannot decode into {name}: expected one of {sorted(SCHEMAS)}")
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


def _from_wire(wire: dict, expected_type: type[Message]) -> Message:
    """Validate one unpacked wire map (msgpack or JSON) as a message of ``expected_type``."""
    name = expected_type.__name__
    schema = wire.pop(_SCHEMA_FIELD, None)
    version = wire.pop(_VERSION_FIELD, None)
    if schema != name:
        raise MessageError(f"schema must be {name!r}, got {schema!r}")
    if version != VERSIONS[name]:
        if isinstance(version, bool) or not isinstance(version, int) or (name, version) not in OLDER_VERSIONS:
            raise MessageError(f"{name} version must be {VERSIONS[name]}, got {version!r}")
        absent = OLDER_VERSIONS[(name, version)]
        if absent.keys() & wire.keys():
            raise MessageError(f"{name} version {version} has no field {sorted(absent.keys() & wire.keys())}")
        wire = {**wire, **absent}
    try:
        return _nested(expected_type, name, wire)
    except MessageError:
        raise
    except (TypeError, ValueError, OverflowError) as error:
        raise MessageError(f"{name}: {error}") from None


def to_json(message: Any) -> str:
    """The message's JSON form as text (the wire map as Foxglove's JSON-Schema parser takes it: see
    ``JSON_OMITTED_WHEN_NONE`` and ``json_schema``); validated first."""
    return json.dumps(_json_form(type(message).__name__, _tagged_wire(message)), separators=(",", ":"),
                      allow_nan=False)


def _json_form(name: str, wire: dict[str, Any]) -> dict[str, Any]:
    """A wire map in its JSON form: mode keys as strings (JSON's only key type), None fields left out, particles
    as ``{"x", "y", "theta"}`` objects (Foxglove's parser takes no null, nor arrays of arrays)."""
    wire = {key: value for key, value in wire.items()
            if not (value is None and key in JSON_OMITTED_WHEN_NONE.get(name, ()))}
    if name == "Belief":
        wire["mode_probabilities"] = {str(mode): p for mode, p in wire["mode_probabilities"].items()}
        wire["particles"] = [dict(zip(_POINT_KEYS, point)) for point in wire["particles"]]
    elif name == "ResetReply":
        wire["pose"] = _json_form("Pose", wire["pose"])
    return wire


def from_json(text: str | bytes, expected_type: type[Message]) -> Message:
    """Parse and validate the JSON form of one message, as ``to_json`` writes it or as it was written before (None
    fields as null, particles as [x, y, theta]); any problem raises ``MessageError``."""
    name = getattr(expected_type, "__name__", repr(expected_type))
    if SCHEMAS.get(name) is not expected_type:
        raise MessageError(f"cannot decode into {name}: expected one of {sorted(SCHEMAS)}")
    if len(text) > MAX_MESSAGE_BYTES:
        raise MessageError(f"payload of {len(text)} bytes exceeds the {MAX_MESSAGE_BYTES}-byte cap")
    try:
        wire = json.loads(text, parse_constant=_no_constant)
    except (ValueError, RecursionError) as error:
        raise MessageError(f"payload is not one JSON object: {error}") from None
    if not isinstance(wire, dict):
        raise MessageError(f"payload must be a JSON object, got {type(wire).__name__}")
    return _from_wire(_wire_of_json(name, wire), expected_type)


def _wire_of_json(name: str, wire: dict[str, Any]) -> dict[str, Any]:
    """The wire map of a JSON form (``_json_form`` undone); what it cannot undo is left for validation to refuse."""
    version = wire.get(_VERSION_FIELD)
    lacking = OLDER_VERSIONS.get((name, version), {}) if isinstance(version, int) else {}  # fields of later versions
    wire = {**dict.fromkeys(f for f in JSON_OMITTED_WHEN_NONE.get(name, ()) if f not in lacking), **wire}
    if name == "Belief":
        if isinstance(wire.get("mode_probabilities"), dict):
            wire["mode_probabilities"] = {_mode_key(key): p for key, p in wire["mode_probabilities"].items()}
        if isinstance(wire.get("particles"), list):
            wire["particles"] = [_point_of_json(i, point) for i, point in enumerate(wire["particles"])]
    elif name == "ResetReply" and isinstance(wire.get("pose"), dict):
        wire["pose"] = _wire_of_json("Pose", wire["pose"])
    return wire


def _point_of_json(index: int, point: Any) -> Any:
    """A particle's ``{"x", "y", "theta"}`` object as the (x, y, θ) triple of the wire map; a triple stays one."""
    if not isinstance(point, dict):
        return point
    if set(point) != set(_POINT_KEYS):
        raise MessageError(f"particles[{index}] must have the keys {list(_POINT_KEYS)}, got {sorted(point)}")
    return [point[key] for key in _POINT_KEYS]


def _no_constant(constant: str):
    raise ValueError(f"{constant} is not a number JSON allows")


def _mode_key(key: str) -> int:
    """A JSON object key naming a mode code ("-1", "4") as the int the message holds."""
    try:
        return int(key)
    except ValueError:
        raise MessageError(f"mode_probabilities key must be a mode code, got {key!r}") from None


def encoding_of(message_type: type) -> str:
    """Zenoh encoding string of a schema, e.g. ``application/msgpack;Pose/v1``."""
    name = message_type.__name__
    return f"application/msgpack;{name}/v{VERSIONS[name]}"


# ---------------------------------------------------------------------------------------------- JSON Schema
# The JSON Schemas are the channel schemas of the recordings and the live Foxglove server, so they keep to what
# Foxglove's JSON-Schema parser takes (tests/unit/_foxglove_parser.py has its rules): one "type" per field and no
# "null", constants with their type, arrays of objects or of numbers only, every object with its "properties".

#: fields a message's JSON form leaves out when they are None (the msgpack wire map holds them as nil)
JSON_OMITTED_WHEN_NONE: dict[str, tuple[str, ...]] = {"Pose": ("x", "y", "theta", "measured_seq"),
                                                      "Event": ("robot_spec",),
                                                      "ResetRequest": ("start", "seed"), "ResetReply": ("seed",)}
#: the keys of one particle in the JSON form
_POINT_KEYS = ("x", "y", "theta")
_NUMBER = {"type": "number"}
_STR = {"type": "string", "maxLength": MAX_TEXT}
_ROBOT = {"type": "string", "pattern": ID_PATTERN}
_MODE = {"type": "integer", "enum": sorted(MODE_CODES)}
_EPISODE = _ROBOT
_SEQ = {"type": "integer", "minimum": 0}
_TRIPLE = {"type": "array", "items": _NUMBER, "minItems": 3, "maxItems": 3}
_PROBABILITY = {"type": "number", "minimum": 0, "maximum": 1}
_POSE_PROPERTIES = {
    "robot": _ROBOT,
    "episode": _EPISODE,
    "seq": _SEQ,
    "stamp": {"type": "number", "minimum": 0},
    "x": {**_NUMBER, "description": "absent when the step has no measurement (as are y, theta and measured_seq)"},
    "y": _NUMBER,
    "theta": _NUMBER,
    "measured_seq": _SEQ,
    "height": {"type": "string", "enum": list(HEIGHTS)},
    "mode": _MODE,
    "source": {"type": "string", "enum": ["", *COMMAND_SOURCES]},
}
_SEED = {"type": "integer", "minimum": 0, "description": "absent when none was given"}
_PROPERTIES: dict[str, dict[str, Any]] = {
    "Pose": _POSE_PROPERTIES,
    "ModeCommand": {
        "robot": _ROBOT,
        "episode": _EPISODE,
        "pose_seq": _SEQ,
        "seq": _SEQ,
        "stamp": {"type": "number", "minimum": 0},
        "mode": _MODE,
        "source": {"type": "string", "enum": list(COMMAND_SOURCES)},
    },
    "Event": {
        "robot": _ROBOT,
        "episode": _EPISODE,
        "seq": _SEQ,
        "stamp": {"type": "number", "minimum": 0},
        "kind": {"type": "string", "enum": list(EVENT_KINDS)},
        "detail": {
            "type": "object",
            "description": "free-form: text keys, each value null, a boolean, a number or text",
            "properties": {},
            "maxProperties": MAX_DETAIL_ITEMS,
            "additionalProperties": {"type": ["null", "boolean", "integer", "number", "string"]},
        },
        "robot_spec": {"type": "object", "properties": {},
                       "description": "a reset event's robot: shared.robot.RobotSpec.to_dict (absent on other events)"},
    },
    "ResetRequest": {
        "course": _STR,
        "start": {**_TRIPLE, "description": "(x, y, theta); absent: the course's start region draws one"},
        "seed": _SEED,
        "supervised": {"type": "boolean"},
    },
    "ResetReply": {
        "course": _STR,
        "seed": _SEED,
        "pose": {"type": "object", "properties": _POSE_PROPERTIES,
                 "required": sorted(_POSE_PROPERTIES.keys() - set(JSON_OMITTED_WHEN_NONE["Pose"]))},
    },
    "Belief": {
        "robot": _ROBOT,
        "episode": _EPISODE,
        "pose_seq": _SEQ,
        "seq": _SEQ,
        "stamp": {"type": "number", "minimum": 0},
        "mode_probabilities": {
            "type": "object",
            "description": "mode code -> probability (integer keys in msgpack, their decimal text in JSON)",
            "properties": {str(mode): _PROBABILITY for mode in sorted(MODE_CODES)},
            "additionalProperties": False,
        },
        "majority": _MODE,
        "mean": _TRIPLE,
        "spread": {"type": "array", "items": {"type": "number", "minimum": 0}, "minItems": 3, "maxItems": 3},
        "model_id": _STR,
        "particles": {"type": "array", "maxItems": MAX_BELIEF_PARTICLES,
                      "description": "[x, y, theta] triples in msgpack, these objects in JSON",
                      "items": {"type": "object", "properties": dict.fromkeys(_POINT_KEYS, _NUMBER),
                                "required": list(_POINT_KEYS), "additionalProperties": False}},
    },
    "CourseMap": {
        "robot": _ROBOT,
        "course": _STR,
        "layout": {"type": "object", "description": "the course as shared.course.Course.to_dict writes it",
                   "properties": {}},
    },
    "ModelAnnouncement": {
        "model_id": _ROBOT,
        "created": {"type": "number", "minimum": 0},
        "schema": _STR,
        "size": {"type": "integer", "minimum": 0},
    },
}


def json_schema(message_type: type) -> dict[str, Any]:
    """JSON Schema (draft 2020-12) of a schema's JSON form (``to_json``), the MCAP channel schema."""
    name = message_type.__name__
    if SCHEMAS.get(name) is not message_type:
        raise ValueError(f"no JSON Schema for {name}: expected one of {sorted(SCHEMAS)}")
    properties = dict(_PROPERTIES[name])
    properties[_SCHEMA_FIELD] = {"type": "string", "const": name}
    properties[_VERSION_FIELD] = {"type": "integer", "const": VERSIONS[name]}
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": f"{name}/v{VERSIONS[name]}",
        "type": "object",
        "properties": properties,
        "required": sorted(properties.keys() - set(JSON_OMITTED_WHEN_NONE.get(name, ()))),
        "additionalProperties": False,
    }

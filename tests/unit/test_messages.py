"""Message codec: round trips, the encoding string, JSON Schemas, and every validation error."""

import dataclasses
import logging
import math

import msgpack
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from services.zenoh_util import RejectCounter
from shared import messages as msg
from shared.robot import HEXAPOD, PIPE

POSE = msg.Pose(robot="hex1", episode="5f0c9a1e-2", seq=4, stamp=1700000000.25, x=1.5, y=-0.25, theta=3.0,
                measured_seq=3, height="low", mode=5, source=msg.CommandSource.OPERATOR)
UNMEASURED = msg.Pose(robot="hex1", episode="5f0c9a1e-2", seq=5, stamp=1700000000.5, x=None, y=None, theta=None,
                      measured_seq=None, height="low", mode=5, source="operator")
EXAMPLES = [
    POSE,
    msg.ModeCommand(robot="hex1", episode="5f0c9a1e-2", pose_seq=4, seq=0, stamp=12.0, mode=4, source="operator"),
    msg.ModeCommand(robot="hex1", episode="5f0c9a1e-2", pose_seq=4, seq=9, stamp=12.0, mode=-1,
                    source=msg.CommandSource.POLICY),
    msg.Event(robot="hex1", episode="5f0c9a1e-2", seq=2, stamp=3.5, kind=msg.EventKind.COLLISION,
              detail={"hit": "wall", "steps": 12, "distance": 1.25, "ok": False, "n": None}),
    msg.Event(robot="hex1", episode="5f0c9a1e-2", seq=0, stamp=0.0, kind="reset"),
    msg.ResetRequest(course="default"),
    msg.ResetRequest(course="default", start=(0.5, 0.5, 0.0), seed=7),
    msg.ResetReply(course="default", seed=7, pose=POSE),
    msg.Belief(robot="hex1", episode="5f0c9a1e-2", pose_seq=4, seq=1, stamp=2.0, mode_probabilities={1: 0.25, 4: 0.75},
               likeliest_mode=4, mean=(1.0, 2.0, 0.5), spread=(0.1, 0.1, 0.0), model_id="m-1"),
    msg.ModelAnnouncement(model_id="m1", created=1700000000.0, schema="HybridModel/v1", size=2048),
    UNMEASURED,
]
CLOUDY = msg.Belief(robot="hex1", episode="5f0c9a1e-2", pose_seq=4, seq=1, stamp=2.0,
                    mode_probabilities={-1: 0.5, 4: 0.5}, likeliest_mode=4, mean=(1.0, 2.0, 0.5),
                    spread=(0.1, 0.1, 0.0), model_id="m-1", particles=((1.0, 2.0, 0.5), (1.1, 2.0, 0.4)))
EXAMPLES.append(CLOUDY)
COURSE_MAP = msg.CourseMap(robot="hex1", course="default",
                           layout={"name": "box", "walls": [{"points": [[0.0, 0.0], [1.0, 0.0]], "thickness": 0.05,
                                                             "closed": True}]})
EXAMPLES.append(COURSE_MAP)
#: a pose of a robot whose state has more dimensions than x, y, theta (a Gymnasium env's observation)
STATEFUL = msg.Pose(robot="cart1", episode="5f0c9a1e-2", seq=4, stamp=2.0, x=0.1, y=-0.2, theta=0.03,
                    measured_seq=4, height="high", mode=2, source="policy", state=(0.1, -0.2, 0.03, 0.4))
EXAMPLES.append(STATEFUL)
EXAMPLES.append(msg.Event(robot="hex1", episode="5f0c9a1e-2", seq=0, stamp=0.0, kind="reset", detail={"course": "pipe"},
                          robot_spec=PIPE.to_dict()))


def wire(message) -> dict:
    return msgpack.unpackb(msg.encode(message), strict_map_key=False)


def pack(fields: dict) -> bytes:
    return msgpack.packb(fields, use_bin_type=True)


@pytest.mark.parametrize("message", EXAMPLES, ids=lambda m: type(m).__name__)
def test_round_trip(message):
    data = msg.encode(message)
    assert msg.decode(data, type(message)) == message
    fields = wire(message)
    assert fields["_schema"] == type(message).__name__ and fields["_v"] == msg.VERSIONS[type(message).__name__]


@pytest.mark.parametrize("message", EXAMPLES, ids=lambda m: type(m).__name__)
def test_json_schema_describes_the_json_form(message):
    import json

    schema = msg.json_schema(type(message))
    optional = set(msg.JSON_OMITTED_WHEN_NONE.get(type(message).__name__, ()))
    assert set(schema["properties"]) == set(wire(message)) and set(schema["required"]) == set(wire(message)) - optional
    assert set(json.loads(msg.to_json(message))) == {key for key, value in wire(message).items()
                                                      if value is not None or key not in optional}
    assert schema["additionalProperties"] is False
    assert schema["title"] == f"{type(message).__name__}/v{msg.VERSIONS[type(message).__name__]}"


def test_a_pose_without_measurement_says_so():
    pose = msg.decode(msg.encode(UNMEASURED), msg.Pose)
    assert not pose.measured and pose.measurement is None and pose.x is None
    assert POSE.measured and POSE.measurement == (1.5, -0.25, 3.0) and POSE.measured_seq == 3


def test_a_pose_carries_a_longer_state_as_a_flat_array():
    assert msg.decode(msg.encode(STATEFUL), msg.Pose).state == (0.1, -0.2, 0.03, 0.4)
    assert wire(STATEFUL)["state"] == [0.1, -0.2, 0.03, 0.4] and wire(POSE)["state"] is None
    assert msg.from_json(msg.to_json(STATEFUL), msg.Pose) == STATEFUL
    assert "state" not in msg.to_json(POSE)
    assert msg.json_schema(msg.Pose)["properties"]["state"]["items"] == {"type": "number"}


def test_a_version_2_pose_reads_without_a_state():
    import json

    old = wire(POSE)
    del old["state"]
    assert msg.decode(pack(old | {"_v": 2}), msg.Pose) == POSE
    text = json.loads(msg.to_json(POSE)) | {"_v": 2}
    assert msg.from_json(json.dumps(text), msg.Pose) == POSE
    with pytest.raises(msg.MessageError, match=r"Pose version 2 has no field \['state'\]"):
        msg.decode(pack(wire(STATEFUL) | {"_v": 2}), msg.Pose)


def test_encoding_string():
    assert msg.encoding_of(msg.Pose) == "application/msgpack;Pose/v3"
    assert msg.encoding_of(msg.ResetRequest) == "application/msgpack;ResetRequest/v2"


def test_messages_of_the_protocol_before_episodes_are_refused():
    old = wire(POSE)
    del old["episode"], old["mode"], old["source"]
    with pytest.raises(msg.MessageError, match="Pose version must be 3, got 1"):
        msg.decode(pack(old | {"_v": 1}), msg.Pose)


def test_decode_converts_integer_coordinates_to_float():
    fields = wire(POSE) | {"x": 2}
    assert msg.decode(pack(fields), msg.Pose).x == 2.0


def mutate(base, **changes) -> bytes:
    fields = wire(base)
    for name, value in changes.items():
        if value is DELETE:
            del fields[name]
        else:
            fields[name] = value
    return pack(fields)


DELETE = object()
COMMAND = EXAMPLES[1]
EVENT = EXAMPLES[3]
BELIEF = EXAMPLES[8]

BAD = [
    (msg.Pose, mutate(POSE, theta=math.nan), "theta must be finite"),
    (msg.Pose, mutate(POSE, x=math.inf), "x must be finite"),
    (msg.Pose, mutate(POSE, y="1.0"), "y must be a number"),
    (msg.Pose, mutate(POSE, x=True), "x must be a number"),
    (msg.Pose, mutate(POSE, seq=-1), "seq must be >= 0"),
    (msg.Pose, mutate(POSE, seq=1.5), "seq must be an int"),
    (msg.Pose, mutate(POSE, seq=2**64 - 1), "fit in 64 bits"),
    (msg.Pose, mutate(POSE, stamp=-1.0), "stamp must be in"),
    (msg.Pose, mutate(POSE, height="mid"), "height must be one of"),
    (msg.Pose, mutate(POSE, robot="a/b"), "robot: invalid robot id"),
    (msg.Pose, mutate(POSE, robot=7), "robot: robot id must be a str"),
    (msg.Pose, mutate(POSE, x=DELETE), "missing ['x']"),
    (msg.Pose, mutate(POSE, z=1.0), "unexpected ['z']"),
    (msg.Pose, mutate(POSE, _schema="ModeCommand"), "schema must be 'Pose'"),
    (msg.Pose, mutate(POSE, _schema=DELETE), "schema must be 'Pose'"),
    (msg.Pose, mutate(POSE, _v=1), "version must be 3"),
    (msg.Pose, mutate(POSE, episode="a*b"), "episode: invalid episode id"),
    (msg.Pose, mutate(POSE, mode=0), "mode must be one of"),
    (msg.Pose, mutate(POSE, x=None), "all set or all null"),
    (msg.Pose, mutate(UNMEASURED, theta=0.5), "all set or all null"),
    (msg.Pose, mutate(POSE, measured_seq=5), "measured_seq (5) cannot come after seq (4)"),
    (msg.Pose, mutate(POSE, source="teleop"), "source must be one of"),
    (msg.Pose, mutate(STATEFUL, state=[]), "state must be a list of 1 to 64 numbers"),
    (msg.Pose, mutate(STATEFUL, state=[0.1] * 65), "state must be a list of 1 to 64 numbers"),
    (msg.Pose, mutate(STATEFUL, state=[0.1, math.nan]), "state[1] must be finite"),
    (msg.Pose, mutate(STATEFUL, state=[0.1, True]), "state must hold numbers only"),
    (msg.Pose, mutate(UNMEASURED, state=[0.1, 0.2, 0.3, 0.4]), "a pose without one"),
    (msg.Pose, mutate(STATEFUL, state=[0.1, -0.2, 0.5, 0.4]), "x, y, theta repeat the state's first three entries"),
    (msg.ModeCommand, mutate(EXAMPLES[1], pose_seq=-1), "pose_seq must be >= 0"),
    (msg.ModeCommand, mutate(EXAMPLES[1], episode=DELETE), "missing ['episode']"),
    (msg.Pose, pack([1, 2, 3]), "must be a msgpack map"),
    (msg.Pose, b"\xc1", "not one msgpack object"),
    (msg.Pose, pack({"a": 1}) + b"\x00", "not one msgpack object"),
    (msg.Pose, b"", "not one msgpack object"),
    (msg.Pose, b"\x00" * (msg.MAX_MESSAGE_BYTES + 1), "exceeds"),
    (msg.Pose, "text", "payload must be bytes"),
    (msg.ModeCommand, mutate(COMMAND, mode=7), "mode must be one of"),
    (msg.ModeCommand, mutate(COMMAND, mode=0), "mode must be one of"),
    (msg.ModeCommand, mutate(COMMAND, mode=4.0), "mode must be an int"),
    (msg.ModeCommand, mutate(COMMAND, source="joystick"), "source must be one of"),
    (msg.Event, mutate(EVENT, kind="explosion"), "kind must be one of"),
    (msg.Event, mutate(EVENT, detail=[1]), "detail must be a map"),
    (msg.Event, mutate(EVENT, detail={"a": [1, 2]}), "detail['a'] must be null"),
    (msg.Event, mutate(EVENT, detail={"a": math.nan}), "must be finite"),
    (msg.Event, mutate(EVENT, detail={str(i): i for i in range(40)}), "at most 32 entries"),
    (msg.Event, mutate(EVENT, detail={1: 2}), "detail key must be a str"),
    (msg.Event, mutate(EVENT, kind="x" * 300), "at most 256 characters"),
    (msg.ResetRequest, mutate(msg.ResetRequest(course="c"), start=[1.0, 2.0]), "start must have 3 numbers"),
    (msg.ResetRequest, mutate(msg.ResetRequest(course="c"), start="abc"), "start must be a list"),
    (msg.ResetRequest, mutate(msg.ResetRequest(course="c"), start=[1.0, math.nan, 0.0]), "start[1] must be finite"),
    (msg.ResetRequest, mutate(msg.ResetRequest(course="c"), seed=-3), "seed must be >= 0"),
    (msg.ResetRequest, mutate(msg.ResetRequest(course="c"), course=None), "course must be a str"),
    (msg.ResetReply, mutate(EXAMPLES[7], pose={"x": 1}), "pose: fields differ"),
    (msg.ResetReply, mutate(EXAMPLES[7], pose=3), "pose must be a Pose map"),
    (msg.Belief, mutate(BELIEF, mode_probabilities={1: 0.5, 4: 0.25}), "must sum to 1"),
    (msg.Belief, mutate(BELIEF, mode_probabilities={1: 1.5, 4: -0.5}), "must be in [0.0, 1.0]"),
    (msg.Belief, mutate(BELIEF, mode_probabilities={9: 1.0}), "mode_probabilities key must be one of"),
    (msg.Belief, mutate(BELIEF, mode_probabilities={}), "non-empty map"),
    (msg.Belief, mutate(BELIEF, likeliest_mode=8), "likeliest_mode must be one of"),
    (msg.Belief, mutate(BELIEF, spread=[0.1, -0.1, 0.0]), "spread[1] must be in"),
    (msg.Belief, mutate(BELIEF, mean=[0.0] * 1000), "mean must have 3 numbers"),
    (msg.ModelAnnouncement, mutate(EXAMPLES[9], model_id="a b"), "invalid model id"),
    (msg.ModelAnnouncement, mutate(EXAMPLES[9], size=-1), "size must be >= 0"),
    (msg.CourseMap, mutate(COURSE_MAP, layout=[1]), "layout must be a map"),
    (msg.CourseMap, mutate(COURSE_MAP, layout={"walls": [{"points": [[0.0, math.inf]]}]}), "must be finite"),
    (msg.CourseMap, mutate(COURSE_MAP, layout={"a": [[[[[[1.0]]]]]]}), "nested more than 5 levels"),
    (msg.CourseMap, mutate(COURSE_MAP, layout={"a": None}), "must be a map, list, text, number or bool"),
    (msg.CourseMap, mutate(COURSE_MAP, layout={2: 1.0}), "layout key must be a str"),
]


@pytest.mark.parametrize("expected_type, data, text", BAD, ids=[text for _, _, text in BAD])
def test_every_validation_error_is_one_message_error(expected_type, data, text):
    with pytest.raises(msg.MessageError) as caught:
        msg.decode(data, expected_type)
    assert text in str(caught.value)
    assert isinstance(caught.value, ValueError)


def test_encode_validates_too():
    with pytest.raises(msg.MessageError, match="mode must be one of"):
        msg.encode(msg.ModeCommand(robot="hex1", episode="e-1", pose_seq=0, seq=0, stamp=1.0, mode=12,
                                   source="operator"))
    with pytest.raises(msg.MessageError, match="cannot encode dict"):
        msg.encode({"x": 1})
    with pytest.raises(msg.MessageError, match="cannot decode into dict"):
        msg.decode(msg.encode(POSE), dict)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=300))
def test_random_bytes_only_ever_raise_message_error(data):
    for expected_type in (msg.Pose, msg.ModeCommand, msg.Event, msg.ResetRequest, msg.Belief):
        try:
            msg.decode(data, expected_type)
        except msg.MessageError:
            pass


objects = st.recursive(
    st.none() | st.booleans() | st.integers(-(2**63), 2**64 - 1) | st.floats() | st.text(max_size=5)
    | st.binary(max_size=5),
    lambda children: st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=6), children, max_size=8),
    max_leaves=20,
)


@settings(max_examples=100, deadline=None)
@given(st.dictionaries(st.sampled_from(["robot", "episode", "seq", "pose_seq", "stamp", "x", "y", "theta", "height",
                                        "mode", "source", "kind", "detail"]), objects), st.sampled_from(sorted(msg.SCHEMAS)))
def test_msgpack_of_wrong_shape_only_raises_message_error(fields, name):
    data = pack(fields | {"_schema": name, "_v": msg.VERSIONS[name]})
    try:
        msg.decode(data, msg.SCHEMAS[name])
    except msg.MessageError:
        pass


def test_reject_counter_counts_per_kind_and_logs_once(caplog):
    counter = RejectCounter(logging.getLogger("test"), "plant")
    with caplog.at_level(logging.WARNING):
        for _ in range(5):
            counter.reject("mimic/a/cmd/mode", msg.MessageError("bad"))
        counter.reject("mimic/a/plant/reset", msg.MessageError("worse"))
    assert counter.counts == {"mimic/a/cmd/mode": 5, "mimic/a/plant/reset": 1}
    assert counter.total == 6
    assert len(caplog.records) == 2


def test_a_flood_over_ever_new_keys_keeps_the_reject_counter_and_the_log_bounded(caplog):
    counter = RejectCounter(logging.getLogger("test"), "policy", max_kinds=64)
    with caplog.at_level(logging.WARNING):
        for i in range(50_000):
            counter.reject(f"mimic/r{i}/mocap/pose", msg.MessageError("garbage"))
    assert len(counter.counts) == 65 and counter.counts[RejectCounter.OTHER] == 50_000 - 64
    assert counter.total == 50_000 and len(caplog.records) == 65


@pytest.mark.parametrize("message", EXAMPLES, ids=lambda m: type(m).__name__)
def test_the_json_form_round_trips_and_validates_against_the_json_schema(message):
    import json

    import jsonschema

    text = msg.to_json(message)
    assert msg.from_json(text, type(message)) == msg.decode(msg.encode(message), type(message))
    jsonschema.Draft202012Validator(msg.json_schema(type(message))).validate(json.loads(text))


def test_the_json_form_written_before_still_reads():
    """Recordings written before the JSON form took Foxglove's parser into account: nulls for a pose without
    measurement, particles as [x, y, theta] triples."""
    import json

    for message in (UNMEASURED, CLOUDY, msg.ResetRequest(course="default"),
                    msg.ResetReply(course="default", seed=None, pose=UNMEASURED)):
        before = msg.decode(msg.encode(message), type(message))
        old = wire(message)
        if isinstance(message, msg.Belief):
            old["mode_probabilities"] = {str(mode): p for mode, p in old["mode_probabilities"].items()}
        assert msg.from_json(json.dumps(old), type(message)) == before
    new = json.loads(msg.to_json(CLOUDY))
    assert new["particles"] == [{"x": 1.0, "y": 2.0, "theta": 0.5}, {"x": 1.1, "y": 2.0, "theta": 0.4}]
    assert "x" not in json.loads(msg.to_json(UNMEASURED))
    with pytest.raises(msg.MessageError, match=r"particles\[1\] must have the keys"):
        msg.from_json(json.dumps({**new, "particles": [new["particles"][0], {"x": 1.0}]}), msg.Belief)
    half = {key: value for key, value in json.loads(msg.to_json(POSE)).items() if key != "theta"}
    with pytest.raises(msg.MessageError, match="all set or all null"):
        msg.from_json(json.dumps(half), msg.Pose)


@pytest.mark.parametrize("text, match", [
    ('{"robot": NaN}', "not one JSON object"),
    ("[1, 2]", "JSON object"),
    ('{"_schema": "Belief", "_v": 4, "mode_probabilities": {"fast": 1.0}}', "mode code"),
    ('{"_schema": "Pose", "_v": 2}', "fields differ"),
])
def test_bad_json_is_a_message_error(text, match):
    expected = msg.Belief if "Belief" in text else msg.Pose
    with pytest.raises(msg.MessageError, match=match):
        msg.from_json(text, expected)


def _belief_of_version_4(belief) -> dict:
    """The wire map a version 4 belief had: the likeliest mode under its old name ``majority``."""
    return {("majority" if key == "likeliest_mode" else key): value for key, value in wire(belief).items()} | {"_v": 4}


def test_beliefs_of_versions_3_and_4_still_decode_and_nothing_older_or_newer_does():
    v4 = _belief_of_version_4(CLOUDY)
    assert msg.decode(pack(v4), msg.Belief) == msg.decode(msg.encode(CLOUDY), msg.Belief)
    v3 = {key: value for key, value in v4.items() if key != "particles"} | {"_v": 3}
    assert msg.decode(pack(v3), msg.Belief) == dataclasses.replace(msg.decode(msg.encode(CLOUDY), msg.Belief),
                                                                   particles=())
    with pytest.raises(msg.MessageError, match="version 3 has no field"):
        msg.decode(pack(v3 | {"particles": []}), msg.Belief)
    with pytest.raises(msg.MessageError, match=r"version 4 has no field \['likeliest_mode'\]"):
        msg.decode(pack(v4 | {"likeliest_mode": 4}), msg.Belief)
    for version in (2, 6, True, "4"):
        with pytest.raises(msg.MessageError, match="version must be 5"):
            msg.decode(pack(v4 | {"_v": version}), msg.Belief)


def test_a_version_4_belief_in_its_json_form_still_reads():
    import json

    old = json.loads(msg.to_json(CLOUDY))
    old["majority"] = old.pop("likeliest_mode")
    assert msg.from_json(json.dumps(old | {"_v": 4}), msg.Belief) == msg.decode(msg.encode(CLOUDY), msg.Belief)


def test_a_belief_carries_a_bounded_particle_cloud():
    belief = CLOUDY
    too_many = wire(belief) | {"particles": [[0.0, 0.0, 0.0]] * (msg.MAX_BELIEF_PARTICLES + 1)}
    with pytest.raises(msg.MessageError, match="at most"):
        msg.decode(pack(too_many), msg.Belief)
    with pytest.raises(msg.MessageError, match="particles\\[0\\]"):
        msg.decode(pack(wire(belief) | {"particles": [[0.0, math.nan, 0.0]]}), msg.Belief)


def test_decode_on_checks_the_robot_against_the_key():
    assert msg.decode_on("mimic/hex1/mocap/pose", msg.encode(POSE), msg.Pose) == POSE
    for key in ("mimic/hex2/mocap/pose", "elsewhere"):
        with pytest.raises(msg.MessageError):
            msg.decode_on(key, msg.encode(POSE), msg.Pose)


@pytest.mark.parametrize("message_type", list(msg.SCHEMAS.values()), ids=list(msg.SCHEMAS))
def test_each_field_is_declared_once_with_its_check_and_built_by_keyword_only(message_type):
    fields = dataclasses.fields(message_type)
    assert all(isinstance(field.metadata.get("check"), msg.Check) for field in fields)
    assert set(msg.json_schema(message_type)["properties"]) == {field.name for field in fields} | {"_schema", "_v"}
    assert all(field.kw_only for field in fields)
    assert all(0 < version < message_type.VERSION for version in message_type.UPGRADES)
    with pytest.raises(TypeError, match="positional"):
        message_type(*[None] * len(fields))


def test_event_kinds_and_command_sources_are_enums_that_travel_as_their_text():
    event, command = EXAMPLES[4], EXAMPLES[2]
    assert wire(event)["kind"] == "reset" and type(wire(event)["kind"]) is str
    assert type(wire(command)["source"]) is str and wire(command)["source"] == "policy"
    decoded = msg.decode(msg.encode(event), msg.Event)
    assert decoded.kind is msg.EventKind.RESET and decoded.kind == "reset"
    assert msg.decode(msg.encode(POSE), msg.Pose).source is msg.CommandSource.OPERATOR
    assert msg.decode(msg.encode(dataclasses.replace(POSE, measured_seq=0, seq=0, source="")), msg.Pose).source == ""
    assert msg.OUTCOMES == ("goal", "collision", "help", "timeout") and set(msg.EVENT_KINDS) == set(msg.EventKind)
    assert all(type(outcome) is str for outcome in msg.OUTCOMES) and msg.TERMINAL_EVENT_KINDS == set(msg.OUTCOMES)
    assert msg.OUTCOME_COLUMNS == {"goal": "success", "collision": "collision", "help": "help", "timeout": "timeout"}


def test_a_reset_event_names_its_robot_and_a_version_2_event_names_none():
    """The robot description travels on the reset event (shared/robot.py), checked as ``RobotSpec.from_dict``
    checks it; an Event of version 2 (written before) reads with none, which the services take as the hexapod."""
    reset = msg.Event(robot="hex1", episode="e-1", seq=0, stamp=0.0, kind="reset", detail={"course": "default"},
                      robot_spec=HEXAPOD.to_dict())
    assert msg.decode(msg.encode(reset), msg.Event).robot_spec == HEXAPOD.to_dict()
    assert msg.from_json(msg.to_json(reset), msg.Event) == reset
    old = {key: value for key, value in wire(reset).items() if key != "robot_spec"} | {"_v": 2}
    assert msg.decode(pack(old), msg.Event).robot_spec is None
    text = msg.to_json(msg.Event(robot="hex1", episode="e-1", seq=0, stamp=0.0, kind="reset")).replace(
        '"_v":3', '"_v":2')
    assert msg.from_json(text, msg.Event).robot_spec is None  # a recorded v2 event's JSON form
    with pytest.raises(msg.MessageError, match="version 2 has no field"):
        msg.decode(pack(old | {"robot_spec": HEXAPOD.to_dict()}), msg.Event)
    bad = {**HEXAPOD.to_dict(), "initial_mode": 9}
    with pytest.raises(msg.MessageError, match="robot_spec: robot 'hexapod': initial mode 9 is none of its modes"):
        msg.decode(pack(wire(reset) | {"robot_spec": bad}), msg.Event)
    with pytest.raises(msg.MessageError, match="robot_spec: a robot description is a map"):
        msg.decode(pack(wire(reset) | {"robot_spec": "hexapod"}), msg.Event)

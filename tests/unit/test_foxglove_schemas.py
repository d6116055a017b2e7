"""Every channel of a recording opens in Foxglove: its JSON Schema passes Foxglove's JSON-Schema parser (both
open-source variants, tests/unit/_foxglove_parser.py), its messages hold the types the parser declares, and every
``foxglove.*`` channel is the official schema of that name (tests/data/foxglove_schemas), field by field."""

from __future__ import annotations

import json
from pathlib import Path

import jsonschema
import pytest
from _foxglove_parser import VARIANTS, FoxgloveParseError, check_message, parse_json_schema
from mcap.reader import make_reader

from services import foxglove, recordings
from services.recordings import EpisodeWriter, read_recording
from shared import gait
from shared import messages as msg

OFFICIAL = Path(__file__).resolve().parent.parent / "data" / "foxglove_schemas"
ROBOT, EPISODE = "hex1", "a1b2c3d4-1"
KEYS = {"Pose": "mimic/hex1/mocap/pose", "ModeCommand": "mimic/hex1/cmd/mode", "Event": "mimic/hex1/events",
        "Belief": "mimic/hex1/policy/belief"}


def official(name: str) -> dict:
    return json.loads((OFFICIAL / f"{name}.json").read_text())


def event(seq: int, kind: str, stamp: float, **detail) -> msg.Event:
    return msg.Event(robot=ROBOT, episode=EPISODE, seq=seq, stamp=stamp, kind=kind, detail=detail)


def episode(source: str, steps: int = 6) -> list:
    """A walk on the default course driven by ``source``: a reset event (with a null in its detail), poses (one
    without a measurement, one late), the commands answering them, a policy's beliefs with particles, the goal."""
    items = [event(0, "reset", 0.0, course="default", seed=None, supervised=False, condition_dropout="0.2")]
    x, y = 0.4, 0.5
    for seq in range(steps + 1):
        stamp = 1.0 + seq
        mode = gait.HS if seq == 0 else 1 + seq % 6
        if seq == 3:  # occluded: the step happened, its pose is unknown
            items.append(msg.Pose(robot=ROBOT, episode=EPISODE, seq=seq, stamp=stamp, x=None, y=None, theta=None,
                                  measured_seq=None, height="high", mode=mode, source="" if seq == 0 else source))
        else:
            measured = seq - 1 if seq == 4 else seq  # a late measurement
            items.append(msg.Pose(robot=ROBOT, episode=EPISODE, seq=seq, stamp=stamp, x=x + 0.1 * measured, y=y,
                                  theta=0.05, measured_seq=measured, height="low" if mode > 3 else "high", mode=mode,
                                  source="" if seq == 0 else source))
        if seq < steps:
            next_mode = 1 + (seq + 1) % 6
            if source == "policy":
                items.append(msg.Belief(robot=ROBOT, episode=EPISODE, pose_seq=seq, seq=seq, stamp=stamp + 0.1,
                                        mode_probabilities={next_mode: 0.75, -1: 0.25}, likeliest_mode=next_mode,
                                        mean=(x, y, 0.0), spread=(0.05, 0.05, 0.01), model_id="m-1",
                                        particles=tuple((x + 0.01 * i, y, 0.0) for i in range(5))))
            items.append(msg.ModeCommand(robot=ROBOT, episode=EPISODE, pose_seq=seq, seq=seq, stamp=stamp + 0.2,
                                         mode=next_mode, source=source))
    items.append(event(1, "goal", 1.0 + steps + 0.5, course="default", steps=steps, reason="reached"))
    return items


def write_recording(directory: Path, source: str) -> Path:
    items = episode(source)
    writer = EpisodeWriter(directory / recordings.DEMOS_SUBDIR / ROBOT, ROBOT, items[0])
    for item in items:
        stamp_ns = int(item.stamp * 1e9)
        writer.add(KEYS[type(item).__name__], item, stamp_ns, stamp_ns)
    return writer.finish(items[-1])


@pytest.fixture(scope="module", params=["operator", "policy"], ids=["demonstration", "trial"])
def recording(request, tmp_path_factory) -> Path:
    path = write_recording(tmp_path_factory.mktemp(request.param), request.param)
    read = read_recording(path)
    assert read.problem is None and read.complete and read.steps == 6
    assert read.kind == ("trial" if request.param == "policy" else "demonstration")
    return path


def channels(path: Path) -> dict[str, tuple[str, dict, list[dict]]]:
    """topic -> (schema name, JSON Schema, messages) of every channel of a recording."""
    found: dict[str, tuple[str, dict, list[dict]]] = {}
    with open(path, "rb") as stream:
        for schema, channel, message in make_reader(stream).iter_messages():
            assert schema.encoding == "jsonschema" and channel.message_encoding == "json"
            entry = found.setdefault(channel.topic, (schema.name, json.loads(schema.data), []))
            entry[2].append(json.loads(message.data))
    return found


def test_the_recordings_hold_every_channel(recording):
    topics = set(channels(recording))
    expected = {KEYS["Pose"], KEYS["ModeCommand"], KEYS["Event"]} | {
        recordings.foxglove_topic(ROBOT, name) for name in ("course", "tf", "pose", "body")}
    assert expected <= topics
    trial = read_recording(recording).kind == "trial"
    assert (KEYS["Belief"] in topics) == (recordings.foxglove_topic(ROBOT, "particles") in topics) == trial


@pytest.mark.parametrize("variant", VARIANTS)
def test_foxglove_parses_every_channel_and_reads_every_message_as_declared(recording, variant):
    failures = []
    for topic, (name, schema, items) in channels(recording).items():
        try:
            datatypes = parse_json_schema(schema, name, variant)
        except FoxgloveParseError as error:
            failures.append(f"{topic} ({name}): {error}")
            continue
        failures += [f"{topic} message {i}: {problem}" for i, item in enumerate(items)
                     for problem in check_message(datatypes, name, item)]
    assert not failures, "\n".join(failures)


def test_every_schema_of_the_bus_parses(recording):
    """Not only the recorded ones: any schema of shared/messages.py may become a channel."""
    for cls in msg.SCHEMAS.values():
        for variant in VARIANTS:
            parse_json_schema(msg.json_schema(cls), cls.__name__, variant)


def test_the_foxglove_channels_are_valid_against_the_official_schemas(recording):
    failures = []
    for topic, (name, _schema, items) in channels(recording).items():
        if not name.startswith("foxglove."):
            continue
        validator = jsonschema.Draft202012Validator(official(name))
        failures += [f"{topic} message {i}: {error.json_path}: {error.message}"
                     for i, item in enumerate(items) for error in validator.iter_errors(item)]
    assert not failures, "\n".join(failures[:20])


def _shape(schema: dict) -> object:
    """The field tree of a schema: per property its type (or oneOf constants) and, for objects and arrays of
    objects, the tree below; what Foxglove's parser reads of it."""
    if "oneOf" in schema:
        return ("oneOf", tuple((a.get("title"), a.get("const")) for a in schema["oneOf"]))
    kind = schema.get("type")
    if kind == "object":
        return ("object", {name: _shape(item) for name, item in schema.get("properties", {}).items()},
                tuple(sorted(schema.get("required", ()))))
    if kind == "array":
        return ("array", _shape(schema["items"]))
    if kind == "integer":  # Lichtblick reads a minimum >= 0 as uint32, others as int32
        return (kind, isinstance(schema.get("minimum"), int) and schema["minimum"] >= 0)
    return (kind, schema.get("contentEncoding"))


@pytest.mark.parametrize("name", sorted(foxglove.SCHEMAS))
def test_each_foxglove_schema_is_the_official_one_field_by_field(name):
    assert _shape(foxglove.SCHEMAS[name]) == _shape(official(name))


def test_the_parser_port_refuses_what_foxglove_refuses():
    """The rules themselves: each of the schema forms the recordings held before is refused with Foxglove's
    message (so the tests above can fail)."""
    cases = {
        '{"type":"object","properties":{"x":{"type":["number","null"]}}}': 'Unsupported type ["number","null"] for x',
        '{"type":"object","properties":{"_schema":{"const":"Event"}}}': "Unsupported type undefined for _schema",
        '{"type":"object","properties":{"p":{"type":"array","items":{"type":"array","items":{"type":"number"}}}}}':
            'Unsupported type "array" for array item p',
        '{"type":"object","properties":{"s":{"oneOf":[{"type":"null"},{"type":"number"}]}}}':
            "oneOf alternatives must have number values",
    }
    for text, message in cases.items():
        for variant in VARIANTS:
            with pytest.raises(FoxgloveParseError, match=message.replace("[", r"\[").replace("]", r"\]")):
                parse_json_schema(json.loads(text), "T", variant)
    free_form = {"type": "object", "properties": {"detail": {"type": "object"}}}
    assert parse_json_schema(free_form, "T", "lichtblick")["T.detail"] == []
    with pytest.raises(FoxgloveParseError, match="properties of T.detail"):
        parse_json_schema(free_form, "T", "foxglove-studio")
    datatypes = parse_json_schema({"type": "object", "properties": {"n": {"type": "integer"}}}, "T", "lichtblick")
    assert datatypes["T"][0].type == "int32"
    assert check_message(datatypes, "T", {"n": None}) == ["n: None is not a int32"]


@pytest.mark.parametrize("variant", VARIANTS)
def test_a_pose_with_a_state_reads_as_a_flat_numeric_array(variant):
    datatypes = parse_json_schema(msg.json_schema(msg.Pose), "Pose", variant)
    pose = msg.Pose(robot=ROBOT, episode=EPISODE, seq=2, stamp=3.0, x=0.1, y=-0.2, theta=0.03, measured_seq=2,
                    height="high", mode=2, source="operator", state=(0.1, -0.2, 0.03, 0.4))
    assert check_message(datatypes, "Pose", json.loads(msg.to_json(pose))) == []
    state = next(field for field in datatypes["Pose"] if field.name == "state")
    assert state.is_array and state.type == "float64"

"""Episode files: written as the logger writes them, read back as demonstrations; torn, abandoned, odd files."""

import base64
import json
import logging
import os
from pathlib import Path

import jsonschema
import msgpack
import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer

from services import recordings
from services.courses import load_course
from services.logger.service import EpisodeLogger
from services.recordings import EpisodeWriter, list_recordings, read_recording
from shared import gait
from shared import messages as msg
from shared.robot import HEXAPOD

EPISODE = "p1-1"


def pose(seq, x, mode=gait.HS, episode=EPISODE, robot="hex1"):
    return msg.Pose(robot=robot, episode=episode, seq=seq, stamp=float(seq), x=x, y=2 * x, theta=0.1 * x,
                    measured_seq=seq, height="high", mode=mode, source="" if seq == 0 else "operator")


def command(pose_seq, mode, episode=EPISODE, robot="hex1"):
    return msg.ModeCommand(robot=robot, episode=episode, pose_seq=pose_seq, seq=pose_seq + 1, stamp=pose_seq + 0.5,
                           mode=mode, source="operator")


def event(kind, episode=EPISODE, **detail):
    return msg.Event(robot="hex1", episode=episode, seq=1, stamp=0.0, kind=kind, detail=detail)


KEYS = {"Pose": "mimic/hex1/mocap/pose", "ModeCommand": "mimic/hex1/cmd/mode", "Event": "mimic/hex1/events",
        "Belief": "mimic/hex1/policy/belief"}


def write(writer, items):
    for t, item in enumerate(items):
        writer.add(KEYS[type(item).__name__], item, t, t)


def walk(n):
    """An episode of n steps: pose, the command answering it, the pose it led to, ..."""
    items = [pose(0, 0.0)]
    for t in range(n):
        mode = 1 + t % 6
        items += [command(t, mode), pose(t + 1, float(t + 1), mode)]
    return items


def record(tmp_path, items, end="goal", chunk_size=4096, course="synthetic"):
    """The logger's file of ``items``; the course is none of the shipped ones unless named (the synthetic poses
    walk far beyond any)."""
    writer = EpisodeWriter(tmp_path / recordings.DEMOS_SUBDIR / "hex1", "hex1", event("reset", course=course, seed=5),
                           chunk_size)
    write(writer, [event("reset", course=course, seed=5), *items])
    if end is None:
        return writer
    write(writer, [event(end)])
    writer.finish(event(end))
    return writer


def test_a_finished_episode_reads_back_as_its_demonstration(tmp_path):
    writer = record(tmp_path, walk(3) + [command(3, gait.LR)])  # the answer to the final pose drove nothing
    recording = read_recording(writer.path)
    assert writer.path.name.endswith(".mcap") and not writer.path.name.endswith(recordings.INCOMPLETE_SUFFIX)
    assert recording.complete and recording.outcome == "goal" and recording.problem is None
    assert recording.unusable_reason is None and recording.steps == 3
    np.testing.assert_array_equal(recording.demonstration.C, [1, 2, 3])
    np.testing.assert_allclose(recording.demonstration.Z[:, 0], [0.0, 1.0, 2.0])
    assert recording.counts == {"Pose": 4, "ModeCommand": 4, "Event": 2, "Belief": 0}
    assert recording.metadata["course"] == "synthetic" and recording.metadata["seed"] == "5"
    assert recording.metadata["episode"] == EPISODE and recording.metadata["operator"] == "operator"
    assert recording.id == writer.path.name[: -len(".mcap")] and recording.id.endswith(EPISODE)
    assert [r.path for r in list_recordings(tmp_path)] == [writer.path]


def test_a_torn_file_keeps_its_finished_chunks(tmp_path):
    writer = record(tmp_path, walk(199), end=None, chunk_size=512)  # never finished: like a kill -9
    size = writer.path.stat().st_size
    assert size > 2000  # several chunks already on disk without any flush or close
    cut = tmp_path / "cut.incomplete.mcap"
    cut.write_bytes(writer.path.read_bytes()[: size * 4 // 5])  # a fifth lost, the last record torn
    steps = []
    for path in (writer.path, cut):
        recording = read_recording(path)
        assert recording.truncated and not recording.complete and "incomplete" in recording.unusable_reason
        np.testing.assert_allclose(recording.demonstration.Z[:, 0], np.arange(recording.steps))
        steps.append(recording.steps)
    assert 20 < steps[1] < steps[0] <= 199


def test_an_abandoned_episode_stays_incomplete(tmp_path):
    path = record(tmp_path, walk(2), end=None).abandon("reset")
    recording = read_recording(path)
    assert path.name.endswith(recordings.INCOMPLETE_SUFFIX)
    assert not recording.truncated and not recording.complete and recording.outcome == "incomplete:reset"
    assert recording.unusable_reason.startswith("incomplete")


def test_other_outcomes_and_short_episodes_are_not_usable(tmp_path):
    assert "'collision'" in read_recording(record(tmp_path, walk(5), end="collision").path).unusable_reason
    assert "fewer than" in read_recording(record(tmp_path, walk(1)).path).unusable_reason


@pytest.mark.parametrize("items, match", [
    ([pose(0, 0.0), pose(1, 1.0, episode="p1-2")], "episodes"),
    ([pose(0, 0.0), pose(1, 1.0, robot="hex2")], "several robots"),
    ([pose(0, 0.0), pose(2, 1.0)], "missing"),
])
def test_a_file_mixing_robots_or_episodes_or_with_gaps_is_refused_with_the_reason(tmp_path, items, match):
    recording = read_recording(record(tmp_path, items).path)
    assert recording.demonstration is None and match in recording.problem
    assert not recording.complete and recording.unusable_reason == recording.problem


def old_format_file(path, items, metadata):
    """A recording as the logger wrote it before its JSON channels: msgpack messages (``bytes`` items are written
    as they are), Belief at version 3 (no particles, the likeliest mode named ``majority``)."""
    with open(path, "wb") as stream:
        writer = Writer(stream)
        writer.start(profile="mimic", library="mimic-logger")
        writer.add_metadata(recordings.METADATA_NAME, metadata)
        ids = {}
        for t, (name, item) in enumerate(items):
            if name not in ids:
                schema = writer.register_schema(name=f"{name}/v{msg.VERSIONS[name]}", encoding="jsonschema",
                                                data=json.dumps(msg.json_schema(msg.SCHEMAS[name])).encode())
                ids[name] = writer.register_channel(topic=KEYS[name], message_encoding="msgpack", schema_id=schema)
            if isinstance(item, msg.Belief):
                wire = msgpack.unpackb(msg.encode(item), strict_map_key=False)
                del wire["particles"]
                wire["majority"] = wire.pop("likeliest_mode")
                data = msgpack.packb({**wire, "_v": 3})
            else:
                data = item if isinstance(item, bytes) else msg.encode(item)
            writer.add_message(ids[name], log_time=t, publish_time=t, data=data, sequence=t)
        writer.finish()
    return path


def belief(pose_seq, particles=()):
    return msg.Belief(robot="hex1", episode=EPISODE, pose_seq=pose_seq, seq=pose_seq, stamp=pose_seq + 0.5,
                      mode_probabilities={1: 0.25, 4: 0.75}, likeliest_mode=4, mean=(1.0, 2.0, 0.1),
                      spread=(0.1, 0.1, 0.05), model_id="m-1", particles=particles)


def test_an_old_msgpack_file_reads_as_before(tmp_path):
    items = [(type(item).__name__, item) for item in [event("reset", course="synthetic"), *walk(3), belief(3)]]
    path = old_format_file(tmp_path / "old.mcap", items + [("Event", event("goal"))],
                           {"robot": "hex1", "episode": EPISODE, "course": "synthetic", "outcome": "goal",
                            "complete": "true"})
    recording = read_recording(path)
    assert recording.problem is None and recording.complete and recording.steps == 3
    np.testing.assert_array_equal(recording.demonstration.C, [1, 2, 3])
    assert recording.counts == {"Pose": 4, "ModeCommand": 3, "Event": 2, "Belief": 1}
    assert recording.model_id == "m-1"


def test_an_invalid_recorded_message_is_reported_not_raised(tmp_path):
    path = old_format_file(tmp_path / "bad.mcap", [("Event", event("reset")), ("Pose", b"\xc1garbage")], {})
    recording = read_recording(path)
    assert "recorded message is invalid" in recording.problem and recording.demonstration is None


def on_course(n):
    """An episode of n straight steps from the default course's start region, with a belief and its particles
    per decision."""
    items = [msg.Pose(robot="hex1", episode=EPISODE, seq=0, stamp=0.0, x=0.4, y=0.475, theta=0.0, measured_seq=0,
                      height="high", mode=gait.HS, source="")]
    for t in range(n):
        items += [belief(t, [(0.4 + 0.1 * t, 0.475 + 0.01 * k, 0.0) for k in range(5)]), command(t, gait.HS),
                  msg.Pose(robot="hex1", episode=EPISODE, seq=t + 1, stamp=t + 1.0, x=0.4 + 0.1 * (t + 1), y=0.475,
                           theta=0.0, measured_seq=t + 1, height="low" if t % 2 else "high", mode=gait.HS,
                           source="policy")]
    return items


def test_every_channel_is_json_that_validates_against_its_schema_and_the_course_is_a_scene(tmp_path):
    writer = EpisodeWriter(tmp_path / recordings.DEMOS_SUBDIR / "hex1", "hex1", event("reset", course="default"))
    write(writer, [event("reset", course="default"), *on_course(3), event("goal")])
    writer.finish(event("goal"))
    seen = {}
    with open(writer.path, "rb") as stream:
        for schema, channel, message in make_reader(stream).iter_messages():
            assert (schema.encoding, channel.message_encoding) == ("jsonschema", "json")
            body = json.loads(message.data)
            jsonschema.validators.validator_for(json.loads(schema.data))(json.loads(schema.data)).validate(body)
            seen.setdefault(channel.topic, []).append((schema.name, body))
    fox = "mimic/hex1/foxglove/"
    assert {topic: {name for name, _ in items} for topic, items in seen.items() if topic.startswith(fox)} == {
        fox + "course": {"foxglove.SceneUpdate"}, fox + "tf": {"foxglove.FrameTransform"},
        fox + "pose": {"foxglove.PoseInFrame"}, fox + "body": {"foxglove.SceneUpdate"},
        fox + "particles": {"foxglove.PointCloud"}}
    (_, scene), = seen[fox + "course"]
    entities = {entity["id"]: entity for entity in scene["entities"]}
    course = load_course("default")
    assert len(entities["walls"]["cubes"]) == sum(len(wall.points) - 1 for wall in course.walls)
    assert entities["overhead"]["triangles"] and entities["low"]["triangles"] and entities["goal"]["lines"]
    assert entities["start"]["lines"][0]["points"][0] == {"x": 0.3, "y": 0.4, "z": 0.006}
    assert [tf["translation"]["x"] for _, tf in seen[fox + "tf"]] == pytest.approx([0.4, 0.5, 0.6, 0.7])
    assert {tf["child_frame_id"] for _, tf in seen[fox + "tf"]} == {"hex1"}
    _, cloud = seen[fox + "particles"][-1]
    points = np.frombuffer(base64.b64decode(cloud["data"]), dtype="<f4").reshape(-1, 3)
    np.testing.assert_allclose(points[:, :2], [(0.6, 0.475 + 0.01 * k) for k in range(5)], atol=1e-6)
    assert [body["mode"] for _, body in seen["mimic/hex1/cmd/mode"]] == [gait.HS] * 3  # plottable: .mode
    recording = read_recording(writer.path)
    assert recording.problem is None and recording.kind == "trial" and recording.model_id == "m-1"
    assert recording.counts == {"Pose": 4, "ModeCommand": 3, "Event": 2, "Belief": 3}


def test_a_missing_directory_lists_nothing(tmp_path):
    assert list_recordings(tmp_path / "nowhere") == []


def test_a_file_renamed_while_listing_is_skipped(tmp_path, monkeypatch):
    monkeypatch.setattr(recordings, "recording_files", lambda data_dir, robot=None: [tmp_path / "gone.mcap"])
    assert list_recordings(tmp_path) == []


def test_the_logger_keeps_only_its_episodes_messages(tmp_path):
    logger = EpisodeLogger("hex1", tmp_path, 4096, logging.getLogger("test"), linger=60.0)
    feed = [
        ("cmd", KEYS["ModeCommand"], command(9, 1, episode="p1-0")),  # the previous episode's straggler
        ("event", KEYS["Event"], event("reset", course="default")),
        ("pose", KEYS["Pose"], pose(0, 0.0)),
        ("cmd", KEYS["ModeCommand"], command(0, 2)),
        ("pose", KEYS["Pose"], pose(1, 1.0, 2)),
        ("event", KEYS["Event"], event("goal", pose_seq=1)),
        ("cmd", KEYS["ModeCommand"], command(1, 4)),  # answers the final pose, arrived after the outcome: kept
        ("pose", KEYS["Pose"], pose(0, 5.0, episode="p1-2")),  # the next episode, its reset still on the way
        ("cmd", KEYS["ModeCommand"], command(1, 1, robot="other")),  # a robot other than the key's: rejected
    ]
    for tag, key, message in feed:
        logger.handle(tag, key, msg.encode(message), 0)
    logger.tick()
    assert logger.finished == []  # still lingering for stragglers
    logger.tick(force=True)
    [recording] = list_recordings(tmp_path)
    assert recording.counts == {"Pose": 2, "ModeCommand": 2, "Event": 2, "Belief": 0}
    np.testing.assert_array_equal(recording.demonstration.C, [2])
    assert logger.received["outside_episode"] == 2 and logger.rejects.total == 1


def test_the_logger_ends_an_episode_only_at_the_outcome_of_its_final_pose(tmp_path):
    """A forged goal (issue #31: after 3 steps, seq 1000, no pose of the episode) leaves the recording open."""
    logger = EpisodeLogger("hex1", tmp_path, 4096, logging.getLogger("test"), linger=0.0)
    items = [event("reset", course="synthetic"), *walk(3), msg.Event(robot="hex1", episode=EPISODE, seq=1000, stamp=0.0,
                                                                     kind="goal", detail={}),
             msg.Event(robot="hex1", episode=EPISODE, seq=1000, stamp=0.0, kind="goal", detail={"pose_seq": 1000})]
    for item in items:
        tag = {"Event": "event", "Pose": "pose", "ModeCommand": "cmd"}[type(item).__name__]
        logger.handle(tag, KEYS[type(item).__name__], msg.encode(item), 0)
    logger.tick(force=True)
    assert logger.finished == [] and logger.stats()["outcomes_dropped"] == {"outcome_without_pose": 1}
    logger.handle("event", KEYS["Event"], msg.encode(event("collision", pose_seq=3)), 0)  # the plant's own
    logger.tick(force=True)
    [recording] = list_recordings(tmp_path)
    assert recording.complete and recording.outcome == "collision"
    assert logger.stats()["outcomes_dropped"] == {"outcome_without_pose": 1, "outcome_pose_never_seen": 1}


def test_a_reset_closes_the_open_episode_as_incomplete(tmp_path):
    logger = EpisodeLogger("hex1", tmp_path, 4096, logging.getLogger("test"))
    for message in (event("reset"), pose(0, 0.0), event("reset", episode="p1-2"), pose(0, 0.0, episode="p1-2")):
        tag = "event" if isinstance(message, msg.Event) else "pose"
        logger.handle(tag, KEYS[type(message).__name__], msg.encode(message), 0)
    logger.close()
    outcomes = sorted(r.outcome for r in list_recordings(tmp_path))
    assert outcomes == ["incomplete:reset", "incomplete:shutdown"]


def test_a_pose_far_outside_its_course_marks_the_file_unusable_with_the_reason(tmp_path):
    items = walk(2)  # Z holds the poses at x = 0 and 1 m (the final pose has no command after it)
    items[2] = pose(1, 1e6)  # a corrupted value that still decodes: 1000 km down the corridor
    writer = record(tmp_path, items, course="default")
    recording = read_recording(writer.path)
    assert recording.demonstration is None and "lies outside the course" in recording.unusable_reason
    assert "pose 1 at (1e+06, 2e+06)" in recording.problem and "1 such pose(s)" in recording.problem
    fine = read_recording(record(tmp_path / "ok", walk(2), course="default").path)
    assert fine.problem is None and fine.unusable_reason is None


def test_a_logger_that_cannot_write_keeps_running_says_so_and_records_again_when_it_can(tmp_path):
    logger = EpisodeLogger("hex1", tmp_path, 4096, logging.getLogger("test"))

    def episode(number):
        name = f"p1-{number}"
        items = [event("reset", episode=name, course="synthetic"), pose(0, 0.0, episode=name),
                 command(0, 1, episode=name), pose(1, 1.0, 1, episode=name), command(1, 2, episode=name),
                 pose(2, 2.0, 2, episode=name), event("goal", episode=name, pose_seq=2)]
        for item in items:
            tag = {"Event": "event", "Pose": "pose", "ModeCommand": "cmd"}[type(item).__name__]
            logger.handle(tag, KEYS[type(item).__name__], msg.encode(item), 0)
        logger.tick(force=True)

    episode(1)
    (tmp_path / recordings.DEMOS_SUBDIR).rename(tmp_path / "kept")
    (tmp_path / recordings.DEMOS_SUBDIR).write_text("not a directory")  # every write below it fails
    episode(2)
    assert logger.write_failures == 1 and logger.stats()["write_error"].startswith("p1-2: ")
    (tmp_path / recordings.DEMOS_SUBDIR).unlink()
    (tmp_path / "kept").rename(tmp_path / recordings.DEMOS_SUBDIR)
    episode(3)
    assert logger.stats()["write_error"] is None and logger.stats()["finished"] == 2
    assert [r.metadata["episode"] for r in list_recordings(tmp_path)] == ["p1-1", "p1-3"]
    assert all(r.complete for r in list_recordings(tmp_path))


@pytest.mark.parametrize("damage", ["flip 9 bytes", "200 random bytes"])
@pytest.mark.parametrize("where", [0.3, 0.6, 0.9])
def test_a_damaged_file_is_never_read_wrong_and_the_others_stay_usable(tmp_path, damage, where):
    """Damage in the messages makes the file unusable with the reason (chunk CRCs); damage past them (the summary
    section) leaves every message readable as it was written."""
    good = record(tmp_path, walk(60), chunk_size=512).path
    bad = record(tmp_path, walk(60), chunk_size=512).path
    data = bytearray(bad.read_bytes())
    at = int(len(data) * where)
    rng = np.random.default_rng(int(where * 10))
    if damage == "flip 9 bytes":
        for offset in range(at, at + 9):
            data[offset] ^= 0xFF
    else:
        data[at:at + 200] = rng.integers(0, 256, 200, dtype=np.uint8).tobytes()
    bad.write_bytes(bytes(data))
    listed = {r.path: r for r in list_recordings(tmp_path)}  # reading raises nothing
    assert set(listed) == {good, bad}
    assert listed[good].unusable_reason is None
    damaged, intact = listed[bad], listed[good]
    if damaged.unusable_reason is None:
        np.testing.assert_array_equal(damaged.demonstration.Z, intact.demonstration.Z)
        np.testing.assert_array_equal(damaged.demonstration.C, intact.demonstration.C)
    elif damaged.demonstration is not None:  # what was read before the damage is the episode's own beginning
        np.testing.assert_allclose(damaged.demonstration.Z[:, 0], np.arange(len(damaged.demonstration.Z)))
    assert where > 0.5 or damaged.unusable_reason, damaged  # the messages fill the first half of the file


@pytest.mark.parametrize("field", ["x", "theta"])
def test_a_recorded_pose_that_is_not_finite_makes_the_file_unusable_with_the_reason(tmp_path, field):
    wire = msgpack.unpackb(msg.encode(pose(2, 2.0)), strict_map_key=False)
    items = [("Event", event("reset")), ("Pose", pose(0, 0.0)), ("ModeCommand", command(0, gait.HS)),
             ("Pose", pose(1, 1.0)), ("ModeCommand", command(1, gait.HS)),
             ("Pose", msgpack.packb({**wire, field: float("nan")})), ("Event", event("goal"))]
    folder = tmp_path / recordings.DEMOS_SUBDIR / "hex1"
    folder.mkdir(parents=True)
    path = old_format_file(folder / "nan.mcap", items,
                           {"robot": "hex1", "episode": EPISODE, "complete": "true", "outcome": "goal"})
    [listed] = list_recordings(tmp_path)  # listed, never dropped
    assert listed.path == path and "must be finite" in listed.unusable_reason


def test_a_cached_listing_reads_again_only_the_files_that_changed(tmp_path, monkeypatch):
    writer = record(tmp_path, walk(3))
    reads = []
    real = recordings.read_recording
    monkeypatch.setattr(recordings, "read_recording", lambda path: reads.append(path) or real(path))
    cache: dict = {}
    first = list_recordings(tmp_path, cache=cache)
    assert list_recordings(tmp_path, cache=cache) == first and reads == [writer.path]  # the second read nothing
    stat = writer.path.stat()
    os.utime(writer.path, ns=(stat.st_atime_ns, stat.st_mtime_ns + 1_000_000))  # the file changed
    assert [r.path for r in list_recordings(tmp_path, cache=cache)] == [writer.path] and len(reads) == 2
    writer.path.unlink()
    assert list_recordings(tmp_path, cache=cache) == [] and cache == {}  # a file gone is forgotten


def test_a_re_published_pose_is_counted_not_written(tmp_path):
    """The plant re-publishes its latest pose at a fixed rate: the file holds each step's pose once."""
    items = walk(2)
    repeated = [items[0], items[0], items[1], items[2], items[0], items[2], items[3], items[4], items[4]]
    writer = record(tmp_path, repeated)
    recording = read_recording(writer.path)
    with open(writer.path, "rb") as stream:
        seqs = [json.loads(message.data)["seq"] for _, channel, message in make_reader(stream).iter_messages()
                if channel.topic == KEYS["Pose"]]
    assert seqs == [0, 1, 2] and recording.counts["Pose"] == 3 and recording.steps == 2
    assert writer.repeated_poses == 4 and recording.metadata["n_pose_repeats"] == "4"
    assert recording.metadata["n_poses"] == "3"


def test_the_logger_counts_the_re_published_poses(tmp_path):
    logger = EpisodeLogger("hex1", tmp_path, 4096, logging.getLogger("test"), linger=0.0)
    feed = [("event", event("reset", course="synthetic")), ("pose", pose(0, 0.0)), ("pose", pose(0, 0.0)),
            ("cmd", command(0, 2)), ("pose", pose(0, 0.0)), ("pose", pose(1, 1.0, 2)), ("pose", pose(1, 1.0, 2)),
            ("event", event("goal", pose_seq=1))]
    keys = {"event": KEYS["Event"], "pose": KEYS["Pose"], "cmd": KEYS["ModeCommand"]}
    for tag, message in feed:
        logger.handle(tag, keys[tag], msg.encode(message), 0)
    logger.tick(force=True)
    [recording] = list_recordings(tmp_path)
    assert recording.counts["Pose"] == 2 and logger.received["pose"] == 5 and logger.received["pose_repeats"] == 3


OLD_RECORDINGS = Path(__file__).resolve().parents[1] / "data" / "recordings"


def _raw_bus_messages(path) -> list[tuple[str, dict]]:
    """(schema record name, JSON map) of every bus message of a recording, as it was written."""
    with open(path, "rb") as stream:
        return [(schema.name, json.loads(message.data)) for schema, _, message in make_reader(stream).iter_messages()
                if schema.name.split("/")[0] in msg.SCHEMAS]


@pytest.mark.parametrize("name, kind, outcome, counts", [
    ("demonstration", "demonstration", "timeout", {"Pose": 13, "ModeCommand": 12, "Event": 2, "Belief": 0}),
    ("trial", "trial", "goal", {"Pose": 60, "ModeCommand": 59, "Event": 2, "Belief": 59}),
])
def test_recordings_written_by_the_logger_before_the_messages_were_declared_once_still_read(name, kind, outcome,
                                                                                             counts):
    """tests/data/recordings/ holds files of main dbd993c (Belief/v4, its likeliest mode named ``majority``)."""
    path = OLD_RECORDINGS / f"{name}.mcap"
    raw = _raw_bus_messages(path)
    recording = read_recording(path)
    assert recording.problem is None and recording.complete and not recording.truncated
    assert (recording.kind, recording.outcome, recording.counts) == (kind, outcome, counts)
    assert recording.steps == counts["ModeCommand"] and recording.metadata["condition_dropout"] == "0.2"
    assert np.isnan(recording.demonstration.Z).any()  # poses without a measurement: the omitted JSON fields
    beliefs = [fields for schema, fields in raw if schema.startswith("Belief/")]
    assert all(fields["_v"] == 4 and "majority" in fields for fields in beliefs)
    for schema, fields in raw:
        decoded = msg.from_json(json.dumps(fields), msg.SCHEMAS[schema.split("/")[0]])
        assert msg.from_json(msg.to_json(decoded), type(decoded)) == decoded  # and writes at today's version
        if isinstance(decoded, msg.Belief):
            assert decoded.likeliest_mode == fields["majority"] and len(decoded.particles) == 4
    if beliefs:
        assert recording.model_id == "replay-default"


def test_a_recording_names_the_robot_its_reset_event_names_and_a_file_without_one_is_the_hexapods(tmp_path):
    described = msg.Event(robot="hex1", episode=EPISODE, seq=1, stamp=0.0, kind="reset",
                          detail={"course": "synthetic", "seed": 5}, robot_spec=HEXAPOD.to_dict())
    writer = EpisodeWriter(tmp_path / recordings.DEMOS_SUBDIR / "hex1", "hex1", described)
    write(writer, [described, *walk(2), event("goal")])
    writer.finish(event("goal"))
    recording = read_recording(writer.path)
    assert recording.robot_spec == HEXAPOD and recording.problem is None
    assert json.loads(recording.metadata[recordings.ROBOT_SPEC_KEY]) == HEXAPOD.to_dict()
    older = read_recording(record(tmp_path, walk(2)).path)  # a reset event of no description (Event v2)
    assert recordings.ROBOT_SPEC_KEY not in older.metadata and older.robot_spec == HEXAPOD
    broken = {**HEXAPOD.to_dict(), "initial_mode": 9}
    path = tmp_path / "demo-hex1-x-broken.mcap"
    old_format_file(path, [(type(item).__name__, item) for item in walk(2)],
                    {"course": "synthetic", "complete": "true", "outcome": "goal",
                     recordings.ROBOT_SPEC_KEY: json.dumps(broken)})
    refused = read_recording(path)
    assert refused.problem.startswith("the recorded robot description is invalid: robot 'hexapod': initial mode 9")
    assert refused.unusable_reason == refused.problem

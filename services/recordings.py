"""Episode recordings on disk: one MCAP file per episode, written by the logger and read back by the trainer.

    writer = EpisodeWriter(directory, robot="hex1", reset=reset_event, chunk_size=4096)
    writer.add(key, pose, log_time_ns, publish_time_ns)   # a validated message received on key (False: a repeat)
    writer.finish(terminal_event)                          # or writer.abandon("reason")

    recording = read_recording(path)       # Recording: metadata, the Demonstration, counts, why it is unusable
    recording.kind, recording.training     # demonstration / intervention / trial, and what training learns from it
    list_recordings(data_dir, robot)       # every episode file under data_dir/demos, oldest first (cache=: reuse)

Every channel is JSON with a JSON Schema (schema encoding ``jsonschema``, message encoding ``json``), which
Foxglove decodes without extensions. The bus messages keep their Zenoh keys as topics and their wire map as the
message (``shared.messages.to_json``); beside them, in Foxglove's schemas (services/foxglove.py), under
``mimic/<robot>/foxglove/``: ``course`` (foxglove.SceneUpdate, a shipped course's walls, obstacles, goal and
start region), ``tf`` (foxglove.FrameTransform world -> <robot>, per measured pose), ``pose``
(foxglove.PoseInFrame), ``body`` (the robot as a cube coloured by gait height) and ``particles``
(foxglove.PointCloud, per belief that carries particles). A file holds one pose per step: ``add`` writes a pose's
first arrival and counts the plant's re-publications of it (metadata ``n_pose_repeats``) instead. Files written
before the JSON channels hold msgpack messages (message encoding ``msgpack``) and read the same.

The file is written in small uncompressed chunks handed to the OS after every chunk, so a kill
-9 leaves every finished chunk readable. Until a clean end the file is named ``*.incomplete.mcap``; ``finish``
renames it to ``*.mcap``. A ``demo`` metadata record is written at the start (``complete: false``) and, on a
clean end, again with the outcome and the sample counts; it names the plant's conditions as the reset event does
(``condition_dropout: "0.2"``, ``condition_occlude_overhead: "true"``, ...) and whether it was ``supervised``. A
supervised episode's segments are in its messages: each pose says who commanded the step that reached it, the
``takeover`` event names the pose where the operator took over, and each belief names the policy's model.

Reading never raises for a bad file: a torn tail keeps what came before it (``truncated``), and a file whose
records or messages cannot be decoded, or that mixes robots or episodes, comes back with ``problem`` set.
"""

from __future__ import annotations

import json
import math
import struct
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from mcap.exceptions import McapError
from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from services import foxglove
from services.courses import shipped_course
from shared import demos, messages
from shared.robot import HEXAPOD, RobotSpec

COMPLETE_SUFFIX = ".mcap"
INCOMPLETE_SUFFIX = ".incomplete.mcap"
#: name of the MCAP metadata record describing the episode
METADATA_NAME = "demo"
DEMOS_SUBDIR = "demos"
#: the schemas a recording holds, by the name of their MCAP schema record's first part
RECORDED_SCHEMAS = foxglove.BUS_SCHEMAS
#: topic of one of a recording's Foxglove channels, beside the robot's bus keys
foxglove_topic = foxglove.topic
#: how each message encoding of a recording's bus channels is decoded (msgpack: files written before JSON)
DECODERS = {"json": messages.from_json, "msgpack": messages.decode}
#: the reset event's entries that name the plant's conditions (services.plant.sim.PlantConditions.metadata)
CONDITION_PREFIX = "condition_"
#: the metadata entry holding the robot's description (``RobotSpec.to_dict`` as JSON text, from the reset event);
#: a file without it was written before descriptions travelled, by the hexapod's plant
ROBOT_SPEC_KEY = "robot_spec"


class _FlushingStream:
    """File wrapper that hands every write to the OS at once: the MCAP writer writes a whole chunk per call."""

    def __init__(self, file):
        self._file = file

    def write(self, data) -> int:
        written = self._file.write(data)
        self._file.flush()
        return written

    def tell(self) -> int:
        return self._file.tell()

    def flush(self) -> None:
        self._file.flush()


class EpisodeWriter:
    """One episode's file being written."""

    def __init__(self, directory: Path, robot: str, reset: messages.Event, chunk_size: int = 4096):
        directory.mkdir(parents=True, exist_ok=True)
        stamp = time.strftime("%Y%m%dT%H%M%S", time.gmtime()) + f"{time.time() % 1:.6f}"[1:].replace(".", "_")
        self.stem = directory / f"demo-{robot}-{stamp}-{reset.episode}"
        self.path = self.stem.with_name(self.stem.name + INCOMPLETE_SUFFIX)
        self.robot = robot
        self.episode = reset.episode
        self.counts: Counter[str] = Counter()
        #: the pose seqs written, and how many re-publications of them were not
        self._pose_seqs: set[int] = set()
        self.repeated_poses = 0
        self.sources: set[str] = set()
        self.started = time.time()
        self.metadata = {
            "robot": robot,
            "episode": reset.episode,
            "course": str(reset.detail.get("course", "")),
            "seed": "" if reset.detail.get("seed") is None else str(reset.detail["seed"]),
            "operator": "",
            "outcome": "incomplete",
            "complete": "false",
            "started": f"{self.started:.6f}",
        }
        self.metadata.update({key: _metadata_text(value) for key, value in reset.detail.items()
                              if key.startswith(CONDITION_PREFIX) or key == "supervised"})
        if reset.robot_spec is not None:
            self.metadata[ROBOT_SPEC_KEY] = json.dumps(reset.robot_spec, separators=(",", ":"))
        self._file = open(self.path, "wb")
        self._writer = Writer(_FlushingStream(self._file), chunk_size=chunk_size, compression=CompressionType.NONE)
        self._writer.start(profile="mimic", library="mimic-logger")
        self._schemas = {name: self._writer.register_schema(name=name, encoding="jsonschema",
                                                            data=json.dumps(schema).encode())
                         for name, schema in foxglove.channel_schemas().items()}
        self._channels: dict[str, int] = {}
        self._sequences: Counter[str] = Counter()
        self._writer.add_metadata(METADATA_NAME, self.metadata)
        course = shipped_course(self.metadata["course"])
        if course is not None:
            stamp_ns = int(reset.stamp * 1e9)
            self._add_foxglove("course", foxglove.scene_update(course, stamp_ns), stamp_ns, stamp_ns)

    def _write(self, topic: str, schema: str, text: str, log_time_ns: int, publish_time_ns: int) -> None:
        if topic not in self._channels:
            self._channels[topic] = self._writer.register_channel(topic=topic, message_encoding="json",
                                                                  schema_id=self._schemas[schema])
        self._sequences[topic] += 1
        self._writer.add_message(self._channels[topic], log_time=log_time_ns, publish_time=publish_time_ns,
                                 data=text.encode(), sequence=self._sequences[topic])

    def _add_foxglove(self, name: str, message: dict, log_time_ns: int, publish_time_ns: int) -> None:
        self._write(foxglove_topic(self.robot, name), foxglove.CHANNELS[name],
                    json.dumps(message, separators=(",", ":")), log_time_ns, publish_time_ns)

    def add(self, key: str, message, log_time_ns: int, publish_time_ns: int) -> bool:
        """Append one validated bus message received on ``key``, and its Foxglove views (pose, particles); False
        (nothing written, counted in ``repeated_poses``) for a pose whose ``seq`` is already written: the plant
        re-publishes its latest pose, and the file holds one pose per step."""
        schema = type(message).__name__
        if isinstance(message, messages.Pose):
            if message.seq in self._pose_seqs:
                self.repeated_poses += 1
                return False
            self._pose_seqs.add(message.seq)
        self._write(key, foxglove.bus_schema_name(type(message)), messages.to_json(message), log_time_ns,
                    publish_time_ns)
        self.counts[schema] += 1
        if getattr(message, "source", ""):
            self.sources.add(message.source)
        for name, view in foxglove.views(message):
            self._add_foxglove(name, view, log_time_ns, publish_time_ns)
        return True

    def flush(self) -> None:
        """Close the chunk in progress so everything received so far survives a crash."""
        self._writer.flush()

    def _close(self, outcome: str, complete: bool) -> dict[str, str]:
        self.metadata.update(
            operator=",".join(sorted(self.sources)),
            outcome=outcome,
            complete="true" if complete else "false",
            ended=f"{time.time():.6f}",
            n_poses=str(self.counts["Pose"]),
            n_commands=str(self.counts["ModeCommand"]),
            n_events=str(self.counts["Event"]),
            n_pose_repeats=str(self.repeated_poses),
        )
        self._writer.add_metadata(METADATA_NAME, self.metadata)
        self._writer.finish()
        self._file.close()
        return self.metadata

    def finish(self, terminal: messages.Event) -> Path:
        """Clean end: write the outcome, close, and drop the ``.incomplete`` suffix."""
        self._close(terminal.kind, complete=True)
        final = self.stem.with_name(self.stem.name + COMPLETE_SUFFIX)
        self.path.rename(final)
        self.path = final
        return final

    def abandon(self, reason: str) -> Path:
        """No clean end (new reset, shutdown): close the file but keep it flagged incomplete."""
        self._close(f"incomplete:{reason}", complete=False)
        return self.path


def _metadata_text(value) -> str:
    """A reset event's detail value as MCAP metadata text (str -> str): JSON's spelling for bools and null."""
    return value if isinstance(value, str) else json.dumps(value)


@dataclass
class Recording:
    """One episode file read back."""

    path: Path
    metadata: dict[str, str]
    #: None when the file holds no readable demonstration (see ``problem``)
    demonstration: demos.Demonstration | None
    #: messages read per schema name
    counts: dict[str, int] = field(default_factory=dict)
    #: the file ended before its footer (crash mid-episode): what came before is kept
    truncated: bool = False
    #: why nothing or not everything of the file could be read; None for a sound file
    problem: str | None = None
    #: the pose at which the operator took over from the policy (a supervised episode's takeover event)
    takeover_seq: int | None = None
    #: the model the policy ran (its beliefs name it); "" when no policy drove
    model_id: str = ""
    #: the robot the episode ran (the metadata's description; a file written without one is the hexapod's)
    robot_spec: RobotSpec = HEXAPOD

    @property
    def id(self) -> str:
        """``.../demo-hex1-20261213T200000_123456-a1b2c3d4-3.mcap`` -> ``demo-hex1-20261213T200000_123456-a1b2c3d4-3``."""
        name = self.path.name
        for suffix in (INCOMPLETE_SUFFIX, COMPLETE_SUFFIX):
            if name.endswith(suffix):
                return name[: -len(suffix)]
        return self.path.stem

    @property
    def complete(self) -> bool:
        """A clean end was recorded and the file is whole."""
        return (
            self.problem is None
            and not self.truncated
            and not self.path.name.endswith(INCOMPLETE_SUFFIX)
            and self.metadata.get("complete") == "true"
        )

    @property
    def outcome(self) -> str:
        return self.metadata.get("outcome", "incomplete")


    @property
    def steps(self) -> int:
        return 0 if self.demonstration is None else len(self.demonstration.C)

    @property
    def kind(self) -> str:
        """Who drove the episode (shared/demos.py): demonstration, intervention or trial."""
        return demos.DEMONSTRATION if self.demonstration is None else demos.kind_of(self.demonstration)

    @property
    def training(self) -> demos.Demonstration | None:
        """What a training job learns from this file: a demonstration whole, an intervention's operator segment
        (from the takeover pose), nothing of a policy's trial."""
        if self.demonstration is None or self.kind == demos.TRIAL:
            return None
        if self.kind == demos.INTERVENTION:
            return demos.operator_segment(self.demonstration, self.takeover_seq)
        return self.demonstration

    @property
    def operator_steps(self) -> int:
        return 0 if self.demonstration is None else self.demonstration.sources.count("operator")

    @property
    def unusable_reason(self) -> str | None:
        """Why a default training job leaves this file out (None: it uses it); the rule is shared/demos.py's."""
        if self.problem is not None:
            return self.problem
        return demos.unusable_reason(self.complete, self.outcome, self.operator_steps, self.kind)


def read_recording(path: str | Path) -> Recording:
    """Read one episode file; records after a truncation point are lost, earlier ones kept. Raises only
    ``FileNotFoundError`` (a file renamed or removed since it was listed)."""
    path = Path(path)
    schema_names: dict[int, str] = {}
    channels: dict[int, str] = {}
    decoders: dict[int, object] = {}
    metadata: dict[str, str] = {}
    counts = dict.fromkeys(RECORDED_SCHEMAS, 0)
    poses: list[messages.Pose] = []
    takeover_seq, model_id = None, ""
    truncated, problem = False, None
    with open(path, "rb") as stream:
        try:
            for record in StreamReader(stream, validate_crcs=True).records:
                if isinstance(record, Metadata) and record.name == METADATA_NAME:
                    metadata = dict(record.metadata)
                elif isinstance(record, Schema):
                    schema_names[record.id] = record.name
                elif isinstance(record, Channel):
                    channels[record.id] = schema_names.get(record.schema_id, "").split("/")[0]
                    decoders[record.id] = DECODERS.get(record.message_encoding)
                elif isinstance(record, Message) and channels.get(record.channel_id) in counts:
                    schema = channels[record.channel_id]
                    decoder = decoders[record.channel_id]
                    if decoder is None:
                        raise messages.MessageError(f"channel {record.channel_id} has an unknown message encoding")
                    message = decoder(record.data, messages.SCHEMAS[schema])
                    if schema == "Pose":
                        poses.append(message)
                    elif schema == "Event" and message.kind == "takeover" and takeover_seq is None:
                        takeover_seq = message.detail.get("pose_seq")
                    elif schema == "Belief":
                        model_id = message.model_id
                    counts[schema] += 1
        except (McapError, EOFError, struct.error):  # a torn tail: keep what came before
            truncated = True
        except messages.MessageError as error:
            problem = f"a recorded message is invalid: {error}"
        except (ValueError, OverflowError, MemoryError) as error:  # corrupt record fields inside a chunk
            problem = f"unreadable record: {type(error).__name__}: {error}"
    robot_spec = HEXAPOD
    if problem is None and ROBOT_SPEC_KEY in metadata:
        try:
            robot_spec = RobotSpec.from_dict(json.loads(metadata[ROBOT_SPEC_KEY]))
        except ValueError as error:  # json's errors are ValueErrors too
            problem = f"the recorded robot description is invalid: {error}"
    demonstration = None
    if problem is None:
        try:
            demonstration = demos.from_poses(poses, robot_spec)
            bounds = _shipped_bounds(metadata.get("course", ""))
            strange = None if bounds is None else demos.outside(demonstration, bounds)
            if strange:
                raise ValueError(strange)
            if demos.kind_of(demonstration) == demos.INTERVENTION:
                if not isinstance(takeover_seq, int) or isinstance(takeover_seq, bool):
                    raise ValueError("the operator drove after the policy, but no takeover event names the pose")
                demos.operator_segment(demonstration, takeover_seq)  # the takeover pose is one of the episode's
        except ValueError as error:
            problem = str(error)
            demonstration = None
    return Recording(path, metadata, demonstration, counts, truncated, problem, takeover_seq, model_id, robot_spec)


def _shipped_bounds(course: str) -> tuple[float, float, float, float] | None:
    """A shipped course's geometry bounds, None for any other name."""
    shipped = shipped_course(course)
    return None if shipped is None else shipped.bounds


def recording_files(data_dir: str | Path, robot: str | None = None) -> list[Path]:
    """All episode files under ``data_dir/demos`` (optionally of one robot), oldest first."""
    root = Path(data_dir) / DEMOS_SUBDIR
    if robot is not None:
        root = root / robot
    if not root.is_dir():
        return []

    def age(path: Path) -> tuple[float, str]:
        try:
            return path.stat().st_mtime, path.name
        except FileNotFoundError:  # renamed meanwhile: its new name is listed next time
            return math.inf, path.name

    return sorted(root.rglob(f"*{COMPLETE_SUFFIX}"), key=age)


def list_recordings(data_dir: str | Path, robot: str | None = None, cache: dict | None = None) -> list[Recording]:
    """Every episode file with what was read of it. A file that disappears between the listing and the read
    (the logger renames ``.incomplete.mcap`` to ``.mcap`` when an episode ends) is skipped: its finished version
    is listed by the next call. ``cache``, a dict the caller keeps between calls, holds what was read of each file
    by its size and modification time, so a listing reads again only the files that changed since the last one
    (reading every file each time grows with the recordings)."""
    found, seen = [], {}
    for path in recording_files(data_dir, robot):
        try:
            stat = path.stat()
            signature = (stat.st_size, stat.st_mtime_ns)
            cached = (cache or {}).get(path)
            recording = cached[1] if cached is not None and cached[0] == signature else read_recording(path)
        except FileNotFoundError:
            continue
        seen[path] = (signature, recording)
        found.append(recording)
    if cache is not None:
        cache.clear()
        cache.update(seen)
    return found

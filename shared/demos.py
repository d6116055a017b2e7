"""Read recorded demonstrations (MCAP files written by the logger) back as training sequences.

    from shared import demos
    infos = demos.list_demos("data")                     # complete demonstrations, newest last
    pairs = demos.training_set("data")                   # [(Z (n, 3), C (n,)), ...] for HybridModel.fit
    demo = demos.read_demo(path)                         # one Demo with Z, C, metadata, flags

Following paper §2.1 a demonstration is the sequence of pairs (z_t, m_t): each commanded mode m_t is paired with
the pose z_t = (x, y, θ) it was issued at, i.e. the last pose of the same robot measured before the command, so
C[t] drives Z[t] -> Z[t+1]. "Before" compares the publishers' stamps, not the order messages reached the logger:
messages from two publishers can overtake each other on their way through the router (all services stamp with
the clock of the host they run on; across hosts this needs synchronised clocks). A command counts only if a
newer measurement followed it (it drove a step): the operator's answer to the final pose, which the plant
ignores, is left out. HELP commands end a demonstration and are not part of it. Files are read
record by record and a truncated tail (a crash mid-write) is tolerated: everything before it is kept.
Incomplete demonstrations (``*.incomplete.mcap``, no clean end, or truncated) are excluded unless asked for.

The ``mcap`` import stays inside this module: it is pure-Python data-format code.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from mcap.exceptions import McapError
from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader

from shared import messages
from shared.gait import HELP

COMPLETE_SUFFIX = ".mcap"
INCOMPLETE_SUFFIX = ".incomplete.mcap"
#: name of the MCAP metadata record describing a demonstration
METADATA_NAME = "demo"
DEMOS_SUBDIR = "demos"


@dataclass
class Demo:
    """One demonstration file read back."""

    path: Path
    metadata: dict[str, str]
    #: poses the commands were issued at, (n, 3) = (x, y, θ)
    Z: np.ndarray
    #: the commanded modes, (n,)
    C: np.ndarray
    #: messages read per schema name (Pose, ModeCommand, Event)
    counts: dict[str, int] = field(default_factory=dict)
    #: the file ended before its footer (crash mid-demonstration)
    truncated: bool = False

    @property
    def complete(self) -> bool:
        """A clean end was recorded and the file is whole."""
        return (
            not self.truncated
            and not self.path.name.endswith(INCOMPLETE_SUFFIX)
            and self.metadata.get("complete") == "true"
        )

    @property
    def outcome(self) -> str:
        return self.metadata.get("outcome", "incomplete")


def _schema_of(channel: Channel, schema_names: dict[int, str]) -> str:
    return schema_names.get(channel.schema_id, "").split("/")[0]


def _pairs(poses: list[tuple[float, int, float, float, float]], commands: list[tuple[float, int]]
           ) -> tuple[np.ndarray, np.ndarray]:
    """One robot's (Z, C): each command with the last pose stamped at or before it, if a newer pose followed."""
    if not poses or not commands:
        return np.empty((0, 3)), np.empty(0, dtype=int)
    pose_table = np.array(poses, dtype=float)
    pose_table = pose_table[np.argsort(pose_table[:, 0], kind="stable")]
    command_table = np.array(commands, dtype=float)
    command_table = command_table[np.argsort(command_table[:, 0], kind="stable")]
    index = np.searchsorted(pose_table[:, 0], command_table[:, 0], side="right") - 1
    known = index >= 0
    index, command_table = index[known], command_table[known]
    keep = pose_table[index, 1] < pose_table[:, 1].max()  # a newer measurement exists: the command drove a step
    return pose_table[index[keep], 2:5], command_table[keep, 1].astype(int)


def read_demo(path: str | Path) -> Demo:
    """Read one MCAP demonstration; records after a truncation point are lost, earlier ones kept."""
    path = Path(path)
    schema_names: dict[int, str] = {}
    channels: dict[int, Channel] = {}
    metadata: dict[str, str] = {}
    counts = {"Pose": 0, "ModeCommand": 0, "Event": 0}
    poses: dict[str, list[tuple[float, int, float, float, float]]] = {}
    commands: dict[str, list[tuple[float, int]]] = {}
    truncated = False
    with open(path, "rb") as stream:
        try:
            for record in StreamReader(stream).records:
                if isinstance(record, Metadata) and record.name == METADATA_NAME:
                    metadata = dict(record.metadata)
                elif isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Message) and record.channel_id in channels:
                    schema = _schema_of(channels[record.channel_id], schema_names)
                    if schema == "Pose":
                        pose = messages.decode(record.data, messages.Pose)
                        poses.setdefault(pose.robot, []).append((pose.stamp, pose.seq, pose.x, pose.y, pose.theta))
                    elif schema == "ModeCommand":
                        command = messages.decode(record.data, messages.ModeCommand)
                        if command.mode != HELP:
                            commands.setdefault(command.robot, []).append((command.stamp, command.mode))
                    elif schema != "Event":
                        continue
                    counts[schema] += 1
                elif isinstance(record, Schema):
                    schema_names[record.id] = record.name
        except (McapError, EOFError, struct.error):  # a torn tail: keep what came before
            truncated = True
        except messages.MessageError as error:
            raise ValueError(f"{path}: a recorded message is invalid: {error}") from None
    per_robot = [_pairs(poses.get(robot, []), commands[robot]) for robot in sorted(commands)]
    return Demo(
        path=path,
        metadata=metadata,
        Z=np.concatenate([Z for Z, _ in per_robot]) if per_robot else np.empty((0, 3)),
        C=np.concatenate([C for _, C in per_robot]) if per_robot else np.empty(0, dtype=int),
        counts=counts,
        truncated=truncated,
    )


def demo_files(data_dir: str | Path, robot: str | None = None) -> list[Path]:
    """All demonstration files under ``data_dir/demos`` (optionally of one robot), oldest first."""
    root = Path(data_dir) / DEMOS_SUBDIR
    if robot is not None:
        root = root / robot
    if not root.is_dir():
        return []
    return sorted(root.rglob(f"*{COMPLETE_SUFFIX}"), key=lambda p: (p.stat().st_mtime, p.name))


def list_demos(data_dir: str | Path, robot: str | None = None, include_incomplete: bool = False) -> list[Demo]:
    """Demonstrations with their metadata; incomplete ones only if ``include_incomplete``.

    A file that disappears between the listing and the read (the logger renames ``.incomplete.mcap`` to
    ``.mcap`` when a demonstration ends) is skipped: its finished version is listed by the next call."""
    found = []
    for path in demo_files(data_dir, robot):
        try:
            found.append(read_demo(path))
        except FileNotFoundError:
            continue
    return [demo for demo in found if include_incomplete or demo.complete]


def training_set(
    data_dir: str | Path, robot: str | None = None, outcomes: tuple[str, ...] = ("goal",), min_steps: int = 2
) -> list[tuple[np.ndarray, np.ndarray]]:
    """``[(Z, C), ...]`` for ``HybridModel.fit`` from complete demonstrations ending in one of ``outcomes``
    (successful ones by default, as in the paper) with at least ``min_steps`` commanded steps."""
    return [
        (demo.Z, demo.C)
        for demo in list_demos(data_dir, robot)
        if demo.outcome in outcomes and len(demo.C) >= min_steps
    ]

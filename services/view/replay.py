"""Replay of one recording (``mimic view --file X.mcap``): the recording's bus messages run through the live view's
own ``ViewState`` in log-time order, one frame per message, so the page draws a replayed episode exactly as it drew
it live; the page moves along the frames with a timeline (play, pause, scrub) and plots the mode probabilities and
the commanded against the executed mode over time.

    replay = load_replay(path, course_of, default_course)    # ReplayError: a file that is not a readable recording
    replay = replay_of(stream, "x.mcap", course_of)          # the same of bytes (a file dropped on the page)
    replay["frames"][i]     # {"t", "robot", "pose", "belief", "command", "outcome", "trail", "marks", "outcomes"}
                            # and, for a robot without a map, "series": {"states", "beliefs", "commands"}
    replay["final"]         # the state after the last message (trail, marks and outcomes in full)

A frame holds the robot's latest pose, belief, command and outcome after its message, and how many of the final
trail points, marks and outcomes (and, for a robot without a map, of its per-step series) existed then. A torn
tail (a recording cut by a kill) replays up to the tear.
"""

from __future__ import annotations

import json
import struct
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO

from mcap.exceptions import McapError
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader

from services.recordings import DECODERS, RECORDED_SCHEMAS
from services.view.state import ViewState
from shared import messages
from shared.course import Course

#: ViewState handler of each recorded bus message type
HANDLERS = {"Pose": "on_pose", "Event": "on_event", "ModeCommand": "on_command", "Belief": "on_belief"}


class ReplayError(ValueError):
    """The file cannot be replayed; the message says why."""


def recorded_messages(stream: BinaryIO, name: str) -> list[tuple[int, object]]:
    """(log time ns, decoded message) of the bus channels of the recording read from ``stream`` (named ``name`` in
    errors) in log-time order, up to a torn tail."""
    found: list[tuple[int, object]] = []
    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, str, str]] = {}  # id -> (schema name, message encoding, topic)
    try:
        for record in StreamReader(stream, validate_crcs=True).records:  # in file order: a torn tail is the end
            if isinstance(record, Schema):
                schemas[record.id] = record.name.split("/")[0]
            elif isinstance(record, Channel):
                channels[record.id] = (schemas.get(record.schema_id, ""), record.message_encoding, record.topic)
            elif isinstance(record, Message) and channels.get(record.channel_id, ("",))[0] in RECORDED_SCHEMAS:
                schema, encoding, topic = channels[record.channel_id]
                decoder = DECODERS.get(encoding)
                if decoder is None:
                    raise ReplayError(f"{name}: channel {topic} has an unknown message encoding {encoding!r}")
                found.append((record.log_time, decoder(record.data, messages.SCHEMAS[schema])))
    except messages.MessageError as error:
        raise ReplayError(f"{name}: a recorded message is invalid: {error}") from error
    except (McapError, EOFError, struct.error, ValueError) as error:
        if isinstance(error, ReplayError):
            raise
        if not found:  # else a torn tail: replay what came before it
            raise ReplayError(f"{name} is not a readable MCAP recording ({type(error).__name__}: {error})") from error
    return sorted(found, key=lambda item: item[0])


def load_replay(path: str | Path, course_of: Callable[[str], Course | None], default_course: str = "") -> dict:
    """Every frame of the recording at ``path`` (see the module docstring)."""
    path = Path(path)
    try:
        with open(path, "rb") as stream:
            return replay_of(stream, str(path), course_of, default_course, file=path.name)
    except OSError as error:
        raise ReplayError(f"cannot open {path}: {error.strerror or error}") from error


def replay_of(stream: BinaryIO, name: str, course_of: Callable[[str], Course | None], default_course: str = "",
              file: str | None = None) -> dict:
    """Every frame of the recording read from ``stream`` (``name`` in errors, ``file`` on the page: ``name``'s
    last part by default)."""
    now = [0.0]
    state = ViewState(course_of, default_course, trail_limit=1_000_000, mark_limit=1_000_000, clock=lambda: now[0])
    frames = []
    for log_ns, message in recorded_messages(stream, name):
        now[0] = log_ns / 1e9
        getattr(state, HANDLERS[type(message).__name__])(message)
        robot = state.robots.get(message.robot)
        if robot is None:
            continue
        frame = {"t": round(now[0], 6), "robot": robot.name, "pose": robot.pose, "belief": robot.belief,
                 "command": robot.command, "outcome": robot.outcome, "trail": len(robot.trail),
                 "marks": len(robot.marks), "outcomes": len(state.outcomes)}
        if not robot.spec.step_guard:
            frame["series"] = {"states": len(robot.states.points), "beliefs": len(robot.beliefs.points),
                               "commands": len(robot.commands.points)}
        frames.append(frame)
    if not frames:
        raise ReplayError(f"{name} holds no message of a robot to replay")
    _, final = state.changes_since(0)
    return {"file": file or Path(name).name, "frames": frames, "final": json.loads(json.dumps(final))}

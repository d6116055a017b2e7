"""Write one demonstration (reset -> goal/collision/help/timeout) as one MCAP file.

    recorder = DemoRecorder(path_dir, robot="hex1", reset=reset_event, chunk_size=4096)
    recorder.add(key, "Pose", payload, log_time_ns)      # payload: the msgpack bytes as received
    recorder.finish(terminal_event)   # or recorder.abandon("reason")

Channels are the Zenoh key expressions, message encoding ``msgpack``, schema the message's JSON Schema
(encoding ``jsonschema``). The file is written in small uncompressed chunks and flushed to the OS after every
chunk, so a kill -9 leaves every finished chunk readable. Until a clean end the file is named
``*.incomplete.mcap``; ``finish`` renames it to ``*.mcap``. A ``demo`` metadata record is written at the start
(``complete: false``) and, on a clean end, again with the outcome and the sample counts.
"""

from __future__ import annotations

import json
import time
from collections import Counter
from pathlib import Path

from mcap.writer import CompressionType, Writer

from shared import messages
from shared.demos import COMPLETE_SUFFIX, INCOMPLETE_SUFFIX, METADATA_NAME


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


class DemoRecorder:
    """One demonstration file being written."""

    def __init__(self, directory: Path, robot: str, reset: messages.Event, chunk_size: int = 4096):
        directory.mkdir(parents=True, exist_ok=True)
        stamp = time.strftime("%Y%m%dT%H%M%S", time.gmtime()) + f"{time.time() % 1:.6f}"[1:].replace(".", "_")
        self.stem = directory / f"demo-{robot}-{stamp}-e{reset.seq}"
        self.path = self.stem.with_name(self.stem.name + INCOMPLETE_SUFFIX)
        self.robot = robot
        self.counts: Counter[str] = Counter()
        self.sources: set[str] = set()
        self.started = time.time()
        self.metadata = {
            "robot": robot,
            "course": str(reset.detail.get("course", "")),
            "seed": "" if reset.detail.get("seed") is None else str(reset.detail["seed"]),
            "operator": "",
            "outcome": "incomplete",
            "complete": "false",
            "started": f"{self.started:.6f}",
            "reset_seq": str(reset.seq),
        }
        self._file = open(self.path, "wb")
        self._writer = Writer(_FlushingStream(self._file), chunk_size=chunk_size, compression=CompressionType.NONE)
        self._writer.start(profile="mimic", library="mimic-logger")
        self._schemas = {
            name: self._writer.register_schema(
                name=f"{name}/v{messages.VERSIONS[name]}",
                encoding="jsonschema",
                data=json.dumps(messages.json_schema(messages.SCHEMAS[name])).encode(),
            )
            for name in ("Pose", "ModeCommand", "Event")
        }
        self._channels: dict[str, int] = {}
        self._writer.add_metadata(METADATA_NAME, self.metadata)

    def add(self, key: str, schema: str, payload: bytes, log_time_ns: int, publish_time_ns: int,
            source: str = "") -> None:
        """Append one already validated message received on ``key``."""
        if key not in self._channels:
            self._channels[key] = self._writer.register_channel(
                topic=key, message_encoding="msgpack", schema_id=self._schemas[schema]
            )
        self.counts[schema] += 1
        if source:
            self.sources.add(source)
        self._writer.add_message(
            self._channels[key],
            log_time=log_time_ns,
            publish_time=publish_time_ns,
            data=payload,
            sequence=self.counts[schema],
        )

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

"""Where the trainer's inputs and outputs live on disk.

``ModelStore``: one ``<id>.msgpack`` (the model bundle, ``ModelBundle.to_bytes()``) and one ``<id>.json``
(``ModelPublic``) per model, each written to a temporary file and moved into place with ``os.replace``, blob
first: a model is listed once its JSON exists, so a crash never exposes half a model. Survives restarts.

``DemoCatalog``: the logger's episode recordings (services/recordings.py) under ids derived from their file
names, re-read only when a file changes.
"""

from __future__ import annotations

import logging
import os
import tempfile
import threading
from pathlib import Path

from pydantic import ValidationError

from services.trainer.schemas import DemoPublic, ModelPublic
from services.recordings import read_recording, recording_files
from shared import demos

log = logging.getLogger("mimic.trainer")

BLOB_SUFFIX = ".msgpack"
META_SUFFIX = ".json"


def _atomic_write(path: Path, data: bytes) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as handle:
            handle.write(data)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


class ModelStore:
    """Fitted models on disk, indexed in memory (only this process writes the directory)."""

    def __init__(self, directory: Path):
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self._lock = threading.Lock()
        self._index: dict[str, ModelPublic] = {}
        for meta_path in sorted(self.directory.glob(f"*{META_SUFFIX}")):
            try:
                model = ModelPublic.model_validate_json(meta_path.read_bytes())
            except (OSError, ValidationError) as error:
                log.warning("skipping unreadable model metadata %s: %s", meta_path.name, error)
                continue
            if model.id != meta_path.stem or not self._blob_path(model.id).is_file():
                log.warning("skipping %s: id mismatch or blob missing", meta_path.name)
                continue
            self._index[model.id] = model

    def _blob_path(self, model_id: str) -> Path:
        return self.directory / f"{model_id}{BLOB_SUFFIX}"

    def save(self, model: ModelPublic, blob: bytes) -> None:
        """Write the blob, then its record; when either write fails (a full disk) neither stays behind."""
        _atomic_write(self._blob_path(model.id), blob)
        try:
            _atomic_write(self.directory / f"{model.id}{META_SUFFIX}", model.model_dump_json(indent=1).encode())
        except BaseException:
            self._blob_path(model.id).unlink(missing_ok=True)
            raise
        with self._lock:
            self._index[model.id] = model

    def list(self) -> list[ModelPublic]:
        """All models, oldest first."""
        with self._lock:
            return sorted(self._index.values(), key=lambda m: (m.created, m.id))

    def get(self, model_id: str) -> ModelPublic | None:
        with self._lock:
            return self._index.get(model_id)

    def blob(self, model_id: str) -> bytes | None:
        if self.get(model_id) is None:
            return None
        return self._blob_path(model_id).read_bytes()

    def latest(self) -> ModelPublic | None:
        models = self.list()
        return models[-1] if models else None

    def __len__(self) -> int:
        with self._lock:
            return len(self._index)


class DemoCatalog:
    """The episode recordings under ``data_dir/demos`` with their metadata, step counts and usability."""

    def __init__(self, data_dir: Path):
        self.data_dir = Path(data_dir)
        self._lock = threading.Lock()
        self._cache: dict[Path, tuple[tuple[int, int], DemoPublic]] = {}

    @staticmethod
    def _describe(path: Path) -> DemoPublic:
        recording = read_recording(path)
        demonstration, training = recording.demonstration, recording.training
        seed = recording.metadata.get("seed", "")
        return DemoPublic(
            id=recording.id,
            robot=recording.metadata.get("robot", ""),
            episode=recording.metadata.get("episode", ""),
            course=recording.metadata.get("course", ""),
            seed=int(seed) if seed.isdigit() else None,
            outcome=recording.outcome,
            complete=recording.complete,
            steps=recording.steps,
            kind=recording.kind,
            operator_steps=recording.operator_steps,
            takeover_seq=recording.takeover_seq,
            model_id=recording.model_id,
            start=None if demonstration is None or not len(demonstration.Z) else demonstration.Z[0].tolist(),
            digest=None if training is None else demos.training_digest(training.Z, training.C, training.previous_mode),
            usable=recording.unusable_reason is None,
            unusable_reason=recording.unusable_reason,
        )

    def scan(self) -> dict[str, tuple[Path, DemoPublic]]:
        """``{id: (path, description)}`` of every demonstration file, complete or not, oldest first."""
        found: dict[str, tuple[Path, DemoPublic]] = {}
        with self._lock:
            cache: dict[Path, tuple[tuple[int, int], DemoPublic]] = {}
            for path in recording_files(self.data_dir):
                try:
                    stat = path.stat()
                    signature = (stat.st_mtime_ns, stat.st_size)
                    cached = self._cache.get(path)
                    info = cached[1] if cached and cached[0] == signature else self._describe(path)
                except OSError as error:
                    log.warning("skipping unreadable demonstration %s: %s", path.name, error)
                    continue
                cache[path] = (signature, info)
                found[info.id] = (path, info)
            self._cache = cache
        return found

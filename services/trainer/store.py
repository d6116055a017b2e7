"""Where the trainer's inputs and outputs live on disk.

``ModelStore``: one ``<id>.msgpack`` (the model bundle, ``ModelBundle.to_bytes()``, in the envelope the trainer
signed it in when its fit finished, services/security/signing.py) and one ``<id>.json`` (``ModelPublic``) per
model, each written to a temporary file and moved into place with ``os.replace``, blob first: a model is listed
once its JSON exists, so a crash never exposes half a model. Survives restarts. The store signs only what it is
given to add (a finished fit, a rollback): what it reads back, at start and whenever it serves or publishes a
model, must carry this trainer's signature and decode as a bundle that agrees with its record, else it is refused,
never served, and listed with the reason (``refused()``: ``/healthz`` and ``GET /v1/models`` show it). A bundle
and record dropped into the folder, a store file corrupted or one signed by another key are refused that way.
Without a signing key (``MIMIC_INSECURE_UNSIGNED_MODELS``) bundles are stored bare and only their decoding is
checked.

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

from services.security.signing import ModelSigner, ModelVerifier, OpenedBundle, SignatureError, fresh_sequence
from services.trainer.schemas import DemoPublic, ModelPublic, RefusedModelPublic
from services.recordings import read_recording, recording_files
from shared.bundle import ModelBundle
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


class ModelRefused(ValueError):
    """A stored model that is not (or no longer) what this trainer signed: unsigned, foreign or corrupted."""


class ModelStore:
    """Fitted models on disk, indexed in memory (only this process writes the directory).

    ``signer``: signs every bundle added and checks every one read back; None keeps bundles bare (insecure)."""

    def __init__(self, directory: Path, signer: ModelSigner | None = None):
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self._signer = signer
        self._verifier = ModelVerifier(None, allow_unsigned=True) if signer is None else signer.verifier()
        self._lock = threading.Lock()
        self._index: dict[str, ModelPublic] = {}
        self._refused: dict[str, RefusedModelPublic] = {}
        self._highest = 0
        for meta_path in sorted(self.directory.glob(f"*{META_SUFFIX}")):
            try:
                model = ModelPublic.model_validate_json(meta_path.read_bytes())
                if model.id != meta_path.stem:
                    raise ModelRefused(f"the record names model {model.id!r}, not {meta_path.stem!r}")
                opened = self._open(model, self._blob_path(model.id).read_bytes())
                self._check_bundle(model, opened.bundle)
            except (OSError, ValidationError, ValueError) as error:
                self._refuse(meta_path.stem, meta_path.name, error)
                continue
            if signer is not None:  # what the signature says, not what the unsigned record says
                model = model.model_copy(update={"sequence": opened.sequence, "rollback_of": opened.rollback_of})
            self._index[model.id] = model
            self._highest = max(self._highest, model.sequence or 0)
        for blob_path in sorted(self.directory.glob(f"*{BLOB_SUFFIX}")):
            if blob_path.stem not in self._index and blob_path.stem not in self._refused:
                self._refuse(blob_path.stem, blob_path.name, ModelRefused("a bundle with no record"))

    def _blob_path(self, model_id: str) -> Path:
        return self.directory / f"{model_id}{BLOB_SUFFIX}"

    def _refuse(self, model_id: str, file: str, error: BaseException) -> None:
        """Take ``model_id`` out of what is served and say why (called at start, or with the lock held)."""
        reason = str(error) if isinstance(error, ValueError) else f"{type(error).__name__}: {error}"
        log.warning("model %s refused (%s): %s", model_id, file, reason)
        self._index.pop(model_id, None)
        self._refused[model_id] = RefusedModelPublic(id=model_id, file=file, reason=reason)

    def _open(self, model: ModelPublic, blob: bytes) -> OpenedBundle:
        """The checked contents of a stored blob; ``ValueError`` saying what is wrong with it."""
        try:
            opened = self._verifier.open(model.id, blob)
        except SignatureError as error:
            raise ModelRefused(f"not signed by this trainer: {error}") from None
        if self._signer is not None and opened.sequence is None:
            raise ModelRefused("not signed by this trainer: its signature carries no sequence number")
        return opened

    @staticmethod
    def _check_bundle(model: ModelPublic, bundle: bytes) -> None:
        decoded = ModelBundle.from_bytes(bundle)
        modes, n_dims = decoded.model.modes_.tolist(), int(decoded.model.n_dims_)
        if modes != model.modes or n_dims != model.n_dims:
            raise ModelRefused(f"the bundle (modes {modes}, {n_dims} dimensions) disagrees with its record (modes "
                               f"{model.modes}, {model.n_dims} dimensions)")

    def _write(self, model: ModelPublic, blob: bytes) -> None:
        """Write the blob, then its record; when either write fails (a full disk) neither stays behind (called with
        the lock held)."""
        _atomic_write(self._blob_path(model.id), blob)
        try:
            _atomic_write(self.directory / f"{model.id}{META_SUFFIX}", model.model_dump_json(indent=1).encode())
        except BaseException:
            self._blob_path(model.id).unlink(missing_ok=True)
            raise
        self._index[model.id] = model
        self._refused.pop(model.id, None)

    def _sealed(self, model_id: str, bundle: bytes, rollback_of: str | None = None) -> tuple[int, bytes]:
        """A new sequence number and the blob to store: ``bundle`` signed with it (bare without a signer)."""
        sequence = self._highest = fresh_sequence(self._highest)
        if self._signer is None:
            return sequence, bundle
        return sequence, self._signer.sign(model_id, bundle, sequence, rollback_of)

    def add(self, model: ModelPublic, bundle: bytes) -> ModelPublic:
        """Sign a freshly fitted ``bundle`` and store it with its record; returns the record as stored (with its
        sequence number)."""
        with self._lock:
            sequence, blob = self._sealed(model.id, bundle)
            stored = model.model_copy(update={"sequence": sequence, "rollback_of": None})
            self._write(stored, blob)
            return stored

    def rollback(self, model_id: str) -> ModelPublic:
        """Make the older model ``model_id`` the latest again: its bundle signed anew with a higher sequence and
        ``rollback_of`` naming the model that was latest; ``KeyError`` for an unknown model, ``ValueError`` for
        the latest one or one refused."""
        with self._lock:
            model = self._index.get(model_id)
            if model is None:
                if model_id in self._refused:
                    raise ModelRefused(f"model {model_id} is refused: {self._refused[model_id].reason}")
                raise KeyError(model_id)
            latest = self._latest_locked()
            if latest is not None and latest.id == model_id:
                raise ValueError(f"model {model_id} is the latest already: nothing to roll back")
            read = self._read_locked(model_id)
            if read is None:
                raise ModelRefused(f"model {model_id} is refused: {self._refused[model_id].reason}")
            bundle = read[1].bundle
            sequence, blob = self._sealed(model_id, bundle, None if latest is None else latest.id)
            stored = model.model_copy(update={"sequence": sequence,
                                              "rollback_of": None if latest is None else latest.id})
            self._write(stored, blob)
            return stored

    def _read_locked(self, model_id: str) -> tuple[bytes, OpenedBundle] | None:
        """The blob of a listed model and its checked contents; one that fails its check now is refused (None)."""
        model = self._index.get(model_id)
        if model is None:
            return None
        try:
            blob = self._blob_path(model_id).read_bytes()
            opened = self._open(model, blob)
            if self._signer is None:  # no signature to show it is intact: it must at least decode
                self._check_bundle(model, opened.bundle)
            elif opened.sequence != model.sequence:
                raise ModelRefused(f"the stored envelope's sequence {opened.sequence} is not the one signed when it "
                                   f"was stored ({model.sequence}): an older envelope was put back")
        except (OSError, ValueError) as error:
            self._refuse(model_id, self._blob_path(model_id).name, error)
            return None
        return blob, opened

    def envelope(self, model_id: str) -> bytes | None:
        """The stored blob of ``model_id`` as it goes on the bus (signed), checked; None when unknown or refused."""
        with self._lock:
            read = self._read_locked(model_id)
            return None if read is None else read[0]

    def bundle(self, model_id: str) -> bytes | None:
        """The bundle bytes of ``model_id`` (``ModelBundle.to_bytes()``), checked; None when unknown or refused."""
        with self._lock:
            read = self._read_locked(model_id)
            return None if read is None else read[1].bundle

    def list(self) -> list[ModelPublic]:
        """All models served, oldest first."""
        with self._lock:
            return sorted(self._index.values(), key=lambda m: (m.created, m.id))

    def refused(self) -> list[RefusedModelPublic]:
        """The models found in the folder and refused, with the reasons."""
        with self._lock:
            return list(self._refused.values())

    def refusal(self, model_id: str) -> RefusedModelPublic | None:
        with self._lock:
            return self._refused.get(model_id)

    def get(self, model_id: str) -> ModelPublic | None:
        with self._lock:
            return self._index.get(model_id)

    def _latest_locked(self) -> ModelPublic | None:
        return max(self._index.values(), key=lambda m: (m.sequence or 0, m.created, m.id), default=None)

    def latest(self) -> ModelPublic | None:
        """The model signed last (a rollback's target after a rollback)."""
        with self._lock:
            return self._latest_locked()

    def latest_envelope(self) -> tuple[ModelPublic, bytes] | None:
        """The latest model that passes its check, with its blob; those that fail are refused on the way."""
        while (latest := self.latest()) is not None:
            blob = self.envelope(latest.id)
            if blob is not None:
                return latest, blob
        return None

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
            robot_spec=recording.robot_spec.name,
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

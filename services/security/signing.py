"""Signed model bundles: the trainer signs each bundle with its Ed25519 key when the fit finishes, a policy loads
only bundles whose signature checks against the public key it was given, and only ones newer than it runs.

    signer = ModelSigner.from_file(Path("model-signing.key"))
    blob = signer.sign("m-abc", bundle_bytes, sequence=17)    # what goes on mimic/models/m-abc
    verifier = ModelVerifier.from_file(Path("model-verify.pub"))
    opened = verifier.open("m-abc", blob)                     # SignatureError unless signed by that key
    opened.bundle, opened.sequence, opened.rollback_of

The envelope is versioned msgpack: ``{"format": "mimic.signed-bundle", "version": 2, "key_id", "model_id",
"sequence", "rollback_of", "bundle", "signature"}``. The signature covers the format, version, model id, sequence,
rollback target and bundle bytes, so a bundle signed as one model cannot be replayed as another, nor an old
signature passed off as a new one. ``sequence`` grows with every signature the trainer makes (its store assigns it,
services/trainer/store.py): a policy takes only a model with a higher sequence than the one it runs, so an old
signed model sent again is refused; a rollback is the trainer signing an older bundle again, with a new sequence
and ``rollback_of`` naming the model it rolls back. Version 1 envelopes (no sequence) are refused, unless unsigned
bundles are allowed too; unsigned bundles are refused unless the verifier was made with ``allow_unsigned=True``
(the ``MIMIC_INSECURE_UNSIGNED_MODELS`` setting, for local experiments). Without a sequence (unsigned, version 1)
a bundle is not ordered: ``sequence`` is None.
"""

from __future__ import annotations

import hashlib
import time
from dataclasses import dataclass
from pathlib import Path

import msgpack
from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import serialization
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey, Ed25519PublicKey

from shared.bundle import MAX_BUNDLE_BYTES

FORMAT = "mimic.signed-bundle"
VERSION = 2
#: bytes the envelope adds to a bundle (keys, ids, a 64-byte signature), with room to spare
ENVELOPE_OVERHEAD = 1024
#: the largest signed bundle a policy accepts
MAX_SIGNED_BYTES = MAX_BUNDLE_BYTES + ENVELOPE_OVERHEAD
_FIELDS = {1: {"format", "version", "key_id", "model_id", "bundle", "signature"},
           2: {"format", "version", "key_id", "model_id", "sequence", "rollback_of", "bundle", "signature"}}


class SignatureError(ValueError):
    """A model blob that is not a bundle signed by the expected key."""


@dataclass(frozen=True)
class OpenedBundle:
    """What a checked envelope holds: the bundle's bytes, its sequence (None: unsigned or version 1, not ordered)
    and the model a rollback undoes (None: no rollback)."""

    bundle: bytes
    sequence: int | None = None
    rollback_of: str | None = None


def key_id(public_key: Ed25519PublicKey) -> str:
    raw = public_key.public_bytes(serialization.Encoding.Raw, serialization.PublicFormat.Raw)
    return hashlib.sha256(raw).hexdigest()[:16]


def _signed_bytes(version: int, model_id: str, bundle: bytes, sequence: int | None = None,
                  rollback_of: str | None = None) -> bytes:
    fields = [FORMAT, version, model_id, bundle] if version == 1 else [FORMAT, version, model_id, sequence,
                                                                       rollback_of, bundle]
    return msgpack.packb(fields, use_bin_type=True)


def fresh_sequence(after: int = 0) -> int:
    """A sequence number for a new signature: the time in microseconds, so it keeps growing across trainer restarts
    and a store made anew, and at least one more than ``after`` (the highest signed so far), so it grows even when
    the clock does not."""
    return max(time.time_ns() // 1000, after + 1)


def generate_key_pair() -> tuple[bytes, bytes]:
    """A new ``(private PEM, public PEM)`` Ed25519 key pair."""
    private = Ed25519PrivateKey.generate()
    private_pem = private.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                        serialization.NoEncryption())
    public_pem = private.public_key().public_bytes(serialization.Encoding.PEM,
                                                   serialization.PublicFormat.SubjectPublicKeyInfo)
    return private_pem, public_pem


class ModelSigner:
    """The trainer's side: signs bundles with a private key."""

    def __init__(self, private_pem: bytes):
        key = serialization.load_pem_private_key(private_pem, password=None)
        if not isinstance(key, Ed25519PrivateKey):
            raise ValueError("the model signing key must be an Ed25519 private key (PEM, PKCS#8)")
        self._key = key
        self.key_id = key_id(key.public_key())

    @classmethod
    def from_file(cls, path: Path) -> ModelSigner:
        return cls(Path(path).read_bytes())

    def sign(self, model_id: str, bundle: bytes, sequence: int, rollback_of: str | None = None) -> bytes:
        """The envelope of ``bundle`` as model ``model_id``, number ``sequence`` (a positive integer larger than any
        this key signed before), rolling back ``rollback_of`` when given."""
        if isinstance(sequence, bool) or not isinstance(sequence, int) or sequence < 1:
            raise ValueError(f"sequence must be a positive integer, got {sequence!r}")
        signature = self._key.sign(_signed_bytes(VERSION, model_id, bundle, sequence, rollback_of))
        return msgpack.packb({"format": FORMAT, "version": VERSION, "key_id": self.key_id, "model_id": model_id,
                              "sequence": sequence, "rollback_of": rollback_of, "bundle": bundle,
                              "signature": signature}, use_bin_type=True)

    def verifier(self) -> ModelVerifier:
        """A verifier trusting this signer's public key (the trainer checks its own store with it)."""
        public = self._key.public_key().public_bytes(serialization.Encoding.PEM,
                                                     serialization.PublicFormat.SubjectPublicKeyInfo)
        return ModelVerifier(public)


class ModelVerifier:
    """The policy's side: opens envelopes signed by the one trusted key."""

    def __init__(self, public_pem: bytes | None, allow_unsigned: bool = False):
        self._key: Ed25519PublicKey | None = None
        if public_pem is not None:
            key = serialization.load_pem_public_key(public_pem)
            if not isinstance(key, Ed25519PublicKey):
                raise ValueError("the model verify key must be an Ed25519 public key (PEM)")
            self._key = key
        if self._key is None and not allow_unsigned:
            raise ValueError("no model verify key given: set MIMIC_MODEL_VERIFY_KEY_FILE, or "
                             "MIMIC_INSECURE_UNSIGNED_MODELS=1 to drive with unsigned models")
        self.allow_unsigned = allow_unsigned

    @classmethod
    def from_file(cls, path: Path | None, allow_unsigned: bool = False) -> ModelVerifier:
        return cls(None if path is None else Path(path).read_bytes(), allow_unsigned)

    def open(self, model_id: str, blob: bytes) -> OpenedBundle:
        """The bundle inside ``blob`` with its sequence if its signature checks (or, when allowed, an unsigned
        bundle, with no sequence)."""
        if len(blob) > MAX_SIGNED_BYTES:
            raise SignatureError(f"model blob of {len(blob)} bytes exceeds the {MAX_SIGNED_BYTES}-byte cap")
        envelope = _envelope(blob)
        if envelope is None:
            if self.allow_unsigned:
                return OpenedBundle(blob)
            raise SignatureError("unsigned model bundle refused (MIMIC_INSECURE_UNSIGNED_MODELS is off)")
        if self._key is None:
            raise SignatureError("signed model bundle, but no verify key was given")
        if envelope["model_id"] != model_id:
            raise SignatureError(f"bundle signed for model {envelope['model_id']!r}, announced as {model_id!r}")
        if envelope["key_id"] != key_id(self._key):
            raise SignatureError(f"bundle signed by key {envelope['key_id']!r}, not the trusted {key_id(self._key)!r}")
        version = envelope["version"]
        sequence, rollback_of = envelope.get("sequence"), envelope.get("rollback_of")
        try:
            self._key.verify(envelope["signature"],
                             _signed_bytes(version, model_id, envelope["bundle"], sequence, rollback_of))
        except InvalidSignature:
            raise SignatureError(f"model {model_id}: the signature does not match the bundle") from None
        if version == 1 and not self.allow_unsigned:
            raise SignatureError(f"model {model_id}: signed bundle of format version 1 carries no sequence number, so "
                                 f"a replay of it could not be told from a new model: refused (the trainer signs "
                                 f"version {VERSION} since; MIMIC_INSECURE_UNSIGNED_MODELS=1 accepts it unordered)")
        return OpenedBundle(envelope["bundle"], sequence, rollback_of)


def _envelope(blob: bytes) -> dict | None:
    """The decoded envelope, None for a blob that is not one (an unsigned bundle); ``SignatureError`` for an
    envelope that is malformed."""
    try:
        value = msgpack.unpackb(blob, raw=False, max_bin_len=MAX_SIGNED_BYTES, max_str_len=1024,
                                max_array_len=0, max_map_len=16)
    except (ValueError, msgpack.ExtraData, msgpack.FormatError, msgpack.StackError):
        return None
    if not isinstance(value, dict) or value.get("format") != FORMAT:
        return None
    version = value.get("version")
    if version not in _FIELDS or set(value) != _FIELDS[version]:
        raise SignatureError(f"malformed signed bundle: fields {sorted(value)}, version {version!r}")
    types = {"key_id": str, "model_id": str, "bundle": bytes, "signature": bytes}
    wrong = [name for name, kind in types.items() if not isinstance(value[name], kind)]
    if version == 2:
        sequence, rollback_of = value["sequence"], value["rollback_of"]
        if isinstance(sequence, bool) or not isinstance(sequence, int) or sequence < 1:
            wrong.append("sequence")
        if rollback_of is not None and not isinstance(rollback_of, str):
            wrong.append("rollback_of")
    if wrong:
        raise SignatureError(f"malformed signed bundle: bad field(s) {wrong}")
    return value

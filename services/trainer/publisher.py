"""Ship fitted models over Zenoh.

* every new model is put on ``mimic/models/<id>`` (live subscribers get it at once);
* a queryable on ``mimic/models/*`` answers ``mimic/models/latest`` with the model signed last (the newest, or a
  rollback's target) and
  ``mimic/models/<id>`` with that one, so a policy started later still gets a model (``session.get``).

Every sample and reply carries the model bundle (``ModelBundle.to_bytes()``, shared/bundle.py: the model, its
baselines and lineage, all a policy needs) in the envelope the trainer signed it in when its fit finished
(services/security/signing.py; the store checks it on every read and never hands out one that fails), as
payload, encoding ``application/msgpack;mimic.model-bundle/v3``, and an encoded ``ModelAnnouncement`` (id,
created, schema, size of the payload) as attachment. A liveliness token ``mimic/<robot>/alive/trainer`` tells launchers the trainer is up.
The session is opened in a background thread: the client waits for its router without
holding up the REST API, and the latest stored model is put once the router is reached.
"""

from __future__ import annotations

import logging
import threading

import zenoh

from services.trainer.schemas import ModelPublic
from services.trainer.store import ModelStore
from services.zenoh_util import client_config, query_json
from shared import keys, messages

log = logging.getLogger("mimic.trainer")


def blob_encoding(model: ModelPublic) -> str:
    return f"application/msgpack;{model.schema_name}"


def announcement(model: ModelPublic, payload: bytes) -> bytes:
    return messages.encode(
        messages.ModelAnnouncement(model_id=model.id, created=model.created, schema=model.schema_name, size=len(payload))
    )


class ModelPublisher:
    """Zenoh side of the trainer; with no endpoints it does nothing (``state == "disabled"``)."""

    def __init__(self, endpoints: list[str], store: ModelStore, alive_key: str):
        self._endpoints = endpoints
        self._store = store
        self._alive_key = alive_key
        self._lock = threading.Lock()
        self._session: zenoh.Session | None = None
        self._entities: list = []
        self._closed = False
        self.state = "connecting" if endpoints else "disabled"

    def start(self) -> None:
        if self._endpoints:
            threading.Thread(target=self._connect, name="trainer-zenoh", daemon=True).start()

    def _connect(self) -> None:
        session = zenoh.open(client_config(self._endpoints))  # blocks until the router answers
        with self._lock:
            if self._closed:
                session.close()
                return
            self._session = session
            self._entities = [
                session.declare_queryable(keys.MODELS_PATTERN, self._answer),
                session.liveliness().declare_token(self._alive_key),
            ]
            self.state = "connected"
        log.info("zenoh connected to %s; serving %s", self._endpoints, keys.LATEST_MODEL_KEY)
        latest = self._store.latest_envelope()
        if latest is not None:
            self._put(*latest)

    def _put(self, model: ModelPublic, payload: bytes) -> None:
        with self._lock:
            if self._session is None:
                return  # not connected yet: _connect puts the latest model once it is
            self._session.put(
                keys.model_key(model.id), payload, encoding=blob_encoding(model), attachment=announcement(model, payload)
            )

    def logger_write_errors(self) -> dict[str, str]:
        """robot -> the write error every logger on the bus reports in its stats (none: nothing to say)."""
        with self._lock:
            session = self._session
        if session is None:
            return {}
        replies = query_json(session, keys.stats_key(keys.ANY_ROBOT, "logger"), timeout=0.5)
        return {str(reply.get("robot")): str(reply["write_error"]) for reply in replies if reply.get("write_error")}

    def publish(self, model: ModelPublic) -> None:
        """Put a newly stored model (a fit, a rollback) on ``mimic/models/<id>``, as the store checks it."""
        payload = self._store.envelope(model.id)
        if payload is not None:
            self._put(model, payload)

    def _answer(self, query: zenoh.Query) -> None:
        """Reply with every stored model whose key (or ``latest``) the query's key expression matches; a model
        whose stored blob fails its check is refused by the store and left out."""
        candidates = [(keys.LATEST_MODEL_KEY, None)]
        candidates += [(keys.model_key(model.id), model) for model in self._store.list()]
        for key, model in candidates:
            if not query.key_expr.intersects(zenoh.KeyExpr(key)):
                continue
            if model is None:
                latest = self._store.latest_envelope()
                if latest is None:
                    continue
                model, payload = latest
            else:
                payload = self._store.envelope(model.id)
                if payload is None:
                    continue
            query.reply(key, payload, encoding=blob_encoding(model), attachment=announcement(model, payload))

    def close(self) -> None:
        with self._lock:
            self._closed = True
            session, self._session = self._session, None
            for entity in self._entities:
                entity.undeclare()
            self._entities = []
        if session is not None:
            session.close()

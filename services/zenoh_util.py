"""Zenoh session configuration shared by every mimic process.

    from services import zenoh_util
    with zenoh.open(zenoh_util.client_config(["tcp/127.0.0.1:7447"])) as session: ...

Scouting (multicast and gossip) is off everywhere: a process only ever talks to the endpoints it is given,
so two test runs or two teams on one machine never find each other by accident. Clients keep retrying their
router forever, so a router restart is survived without any code in the services.
"""

from __future__ import annotations

import json
import logging
import os
import queue
import select
import signal
import threading
import time
from collections import Counter
from collections.abc import Callable

import zenoh

from services.security.auth import BusAuth
from shared import keys, messages

#: what a read-only observer of every robot (the view, the Foxglove bridge) subscribes to: tag -> (key, message type)
OBSERVED = {
    "pose": (keys.pose_key(keys.ANY_ROBOT), messages.Pose),
    "event": (keys.events_key(keys.ANY_ROBOT), messages.Event),
    "cmd": (keys.cmd_key(keys.ANY_ROBOT), messages.ModeCommand),
    "belief": (keys.belief_key(keys.ANY_ROBOT), messages.Belief),
}


def decode_observed(tag: str, key: str, payload: bytes, rejects: RejectCounter, received: Counter) -> object | None:
    """One sample an observer received under ``tag`` of ``OBSERVED``, decoded and counted in ``received``; a
    malformed one is counted in ``rejects`` and gives None."""
    try:
        message = messages.decode_on(key, payload, OBSERVED[tag][1])
    except messages.MessageError as error:
        rejects.reject(key, error)
        return None
    received[tag] += 1
    return message


def parse_endpoints(text: str | list[str]) -> list[str]:
    """``"tcp/127.0.0.1:7447, tcp/127.0.0.1:7448"`` -> list of endpoints; ``ValueError`` on a bad one."""
    items = text if isinstance(text, list) else text.split(",")
    endpoints = [item.strip() for item in items if item.strip()]
    for endpoint in endpoints:
        protocol, _, address = endpoint.partition("/")
        if protocol not in ("tcp", "udp", "tls", "quic", "unixsock-stream", "ws") or not address:
            raise ValueError(f"invalid Zenoh endpoint {endpoint!r}: expected e.g. 'tcp/127.0.0.1:7447'")
    return endpoints


def _base(mode: str, connect: list[str], listen: list[str]) -> zenoh.Config:
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "false")
    conf.insert_json5("connect/endpoints", json.dumps(connect))
    conf.insert_json5("listen/endpoints", json.dumps(listen))
    return conf


def client_config(connect: list[str], wait_seconds: float | None = None, auth: BusAuth | None = None
                  ) -> zenoh.Config:
    """A client that connects only to ``connect`` (its router) and reconnects whenever the router returns.

    ``zenoh.open`` waits for the router forever, or at most ``wait_seconds`` and then raises ``ZError`` (so does
    a router that refuses the credentials). ``auth``: the process's identity, by default the one its
    environment gives (services/security/auth.py).
    """
    if not connect:
        raise ValueError("a client needs at least one connect endpoint, e.g. 'tcp/127.0.0.1:7447'")
    conf = _base("client", connect, [])
    _retry_forever(conf, wait_seconds)
    return (BusAuth.from_env() if auth is None else auth).apply(conf, router=False)


def _retry_forever(conf: zenoh.Config, wait_seconds: float | None = None) -> None:
    """Keep (re)connecting to ``connect`` quickly: services come up in any order and a restarted router is found
    again within ~0.5 s; ``wait_seconds``: give up the first connection after that long instead."""
    timeout_ms = -1 if wait_seconds is None else max(int(wait_seconds * 1000), 1)
    conf.insert_json5("connect/timeout_ms", json.dumps(timeout_ms))
    conf.insert_json5("connect/exit_on_failure", json.dumps(wait_seconds is not None))
    retry = {"period_init_ms": 100, "period_max_ms": 500, "period_increase_factor": 2}
    conf.insert_json5("connect/retry", json.dumps(retry))


def router_config(listen: list[str], auth: BusAuth | None = None, connect: list[str] | None = None
                  ) -> zenoh.Config:
    """A router listening only on ``listen``, with the user dictionary, access control and TLS files of ``auth``
    (by default its environment's); ``connect``: other routers' listen endpoints to link to (README "Two hosts"),
    retried forever, so the routers may start in any order."""
    if not listen:
        raise ValueError("a router needs at least one listen endpoint, e.g. 'tcp/127.0.0.1:7447'")
    conf = _base("router", connect or [], listen)
    if connect:
        _retry_forever(conf)
    return (BusAuth.from_env() if auth is None else auth).apply(conf, router=True)


#: how each message kind travels. What must arrive (commands, plant events) waits for room in a full queue rather
#: than being dropped: a lost outcome leaves its follower waiting. Commands go ahead of the bulky beliefs. Poses and
#: events share one priority, because Zenoh keeps the order within a priority only and an outcome must never
#: overtake the pose before it; poses may be dropped under congestion (the plant re-publishes them).
_QOS = {
    messages.ModeCommand: {"congestion_control": zenoh.CongestionControl.BLOCK,
                           "priority": zenoh.Priority.INTERACTIVE_HIGH},
    messages.Event: {"congestion_control": zenoh.CongestionControl.BLOCK, "priority": zenoh.Priority.DATA},
    messages.Pose: {"congestion_control": zenoh.CongestionControl.DROP, "priority": zenoh.Priority.DATA},
    messages.Belief: {"congestion_control": zenoh.CongestionControl.DROP, "priority": zenoh.Priority.DATA_LOW},
}


def message_publisher(session: zenoh.Session, key: str, message_type: type) -> zenoh.Publisher:
    """A publisher of ``message_type`` messages on ``key``, with its encoding and its kind's QoS (``_QOS``)."""
    return session.declare_publisher(key, encoding=messages.encoding_of(message_type), **_QOS[message_type])


#: seconds a service may take to stop after SIGINT or SIGTERM before it exits anyway (``stop_on_signals``)
STOP_GRACE_SECONDS = 3.0
#: the same for a command that supervises services: time for each of them to stop in turn
SUPERVISOR_STOP_GRACE_SECONDS = 20.0
#: the signals that stop a process
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class _SignalWatcher:
    """Wakes on SIGINT/SIGTERM even while the main thread waits in native code (``zenoh.open`` for a router that
    is not there, a blocking query), where no Python handler can run: the C-level handler writes the signal's number
    to ``signal.set_wakeup_fd``'s pipe, which this thread reads. It sets the stop events, and if the process has not
    ended ``grace`` seconds later, or at a second signal, it exits at once with 128 + the signal's number (no
    traceback; children of a supervisor die with it, services/launcher)."""

    def __init__(self) -> None:
        self.events: list[threading.Event] = []
        self.grace = 0.0
        read_fd, write_fd = os.pipe()
        os.set_blocking(write_fd, False)
        signal.set_wakeup_fd(write_fd, warn_on_full_buffer=False)
        self._read_fd = read_fd
        threading.Thread(target=self._watch, name="signal-watcher", daemon=True).start()

    def _next_stop_signal(self, timeout: float | None) -> int | None:
        """The next SIGINT/SIGTERM written to the pipe (other handled signals are skipped), None after ``timeout``."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            left = None if deadline is None else max(deadline - time.monotonic(), 0.0)
            if not select.select([self._read_fd], [], [], left)[0]:
                return None
            signum = os.read(self._read_fd, 1)[0]
            if signum in STOP_SIGNALS:
                return signum

    def _watch(self) -> None:
        first = self._next_stop_signal(None)
        for event in self.events:
            event.set()
        second = self._next_stop_signal(self.grace)
        if second is not None:
            how = f"a second {signal.Signals(second).name}"
        else:
            how = f"{self.grace:.0f} s after {signal.Signals(first).name}, not stopped yet"
        os.write(2, f"mimic: {how}: exiting now\n".encode())
        os._exit(128 + (second or first))


_watcher: _SignalWatcher | None = None


def _watch_signals(grace: float, stop: threading.Event | None = None) -> None:
    global _watcher
    if _watcher is None:
        _watcher = _SignalWatcher()
    _watcher.grace = max(_watcher.grace, grace)
    if stop is not None:
        _watcher.events.append(stop)


def stop_on_signals(grace: float = STOP_GRACE_SECONDS) -> threading.Event:
    """An event set by SIGINT or SIGTERM, so a service leaves its loop and closes its session cleanly; a process
    that has not ended ``grace`` seconds later (or gets a second signal) exits anyway (``_SignalWatcher``)."""
    stop = threading.Event()
    for signum in STOP_SIGNALS:
        signal.signal(signum, lambda *_: stop.set())
    _watch_signals(grace, stop)
    return stop


def _interrupt(signum: int, frame) -> None:
    raise KeyboardInterrupt(signal.Signals(signum).name)


def interrupt_on_signals(grace: float = SUPERVISOR_STOP_GRACE_SECONDS) -> None:
    """SIGTERM raises ``KeyboardInterrupt`` in the main thread as SIGINT does, so a command's ``with`` blocks (its
    services, sessions, files) close on either; a process that has not ended ``grace`` seconds later (or gets a
    second signal) exits anyway. A command may still take the signals over with ``stop_on_signals``."""
    signal.signal(signal.SIGINT, _interrupt)
    signal.signal(signal.SIGTERM, _interrupt)
    _watch_signals(grace)


def declare_stats(session: zenoh.Session, key: str, snapshot: Callable[[], dict], inbox: Inbox | None = None
                  ) -> zenoh.Queryable:
    """Serve ``snapshot()`` (counters: received, rejected, ...) as JSON on ``key`` for tests and operators,
    plus the ``inbox`` counters; payloads the inbox refused as oversize count as rejected too."""

    def reply(query: zenoh.Query) -> None:
        counters = snapshot()
        if inbox is not None:
            counters |= inbox.counters()
            counters["rejected_total"] = counters.get("rejected_total", 0) + inbox.oversize
        query.reply(key, json.dumps(counters).encode(), encoding=zenoh.Encoding.APPLICATION_JSON)

    return session.declare_queryable(key, reply)


def query_json(session: zenoh.Session, key: str, timeout: float = 2.0) -> list[dict]:
    """All JSON replies to a query on ``key`` (e.g. every service's stats)."""
    replies = session.get(key, timeout=timeout, consolidation=zenoh.ConsolidationMode.NONE)
    return [json.loads(reply.ok.payload.to_bytes()) for reply in replies if reply.ok is not None]


class Inbox:
    """One FIFO fed by Zenoh callbacks and drained by the service's single main thread.

    Callbacks run on Zenoh's threads and only enqueue ``(tag, sample_or_query)``; all decoding and state
    changes happen in the main thread, so services need no locks. Payloads over ``max_payload`` bytes (or a
    subscription's own cap, e.g. for model bundles) are refused in the callback (counted in ``oversize``, and per
    tag in ``oversize_by_tag``: no message is that big), and a full inbox (``maxsize`` items or ``max_bytes`` of
    payload) drops new items (counted in ``dropped``) instead of blocking Zenoh.
    """

    def __init__(self, maxsize: int = 50_000, max_payload: int = messages.MAX_MESSAGE_BYTES, max_bytes: int = 32 << 20):
        self._queue: queue.Queue = queue.Queue(maxsize)
        self._lock = threading.Lock()
        self.max_payload = max_payload
        self.max_bytes = max_bytes
        self.queued_bytes = 0
        self.dropped = 0
        self.oversize = 0
        self.oversize_by_tag: Counter[str] = Counter()
        #: everything that reached the inbox, per tag (what the service's subscriptions cost it)
        self.received_by_tag: Counter[str] = Counter()

    def _put(self, tag: str, item, size: int, max_payload: int) -> None:
        with self._lock:
            self.received_by_tag[tag] += 1
            if size > max_payload:
                self.oversize += 1
                self.oversize_by_tag[tag] += 1
                return
            if self.queued_bytes + size > self.max_bytes:
                self.dropped += 1
                return
            try:
                self._queue.put_nowait((tag, item, size))
            except queue.Full:
                self.dropped += 1
                return
            self.queued_bytes += size

    def subscribe(self, session: zenoh.Session, key: str, tag: str, max_payload: int | None = None) -> zenoh.Subscriber:
        """Samples on ``key`` arrive as ``(tag, sample)``. ``max_payload`` caps this subscription's payloads
        (default: the inbox's ``max_payload``)."""
        limit = self.max_payload if max_payload is None else max_payload

        def enqueue(sample: zenoh.Sample) -> None:
            self._put(tag, sample, len(sample.payload), limit)

        return session.declare_subscriber(key, enqueue)

    def watch(self, session: zenoh.Session, key: str, tag: str) -> zenoh.Subscriber:
        """Liveliness tokens on ``key`` arrive as ``(tag, sample)``: ``SampleKind.PUT`` when one is declared,
        ``DELETE`` when it goes (undeclared, or its session lost)."""
        return session.liveliness().declare_subscriber(key, lambda sample: self._put(tag, sample, 0, self.max_payload))

    def serve(self, session: zenoh.Session, key: str, tag: str) -> zenoh.Queryable:
        """Queries on ``key`` arrive as ``(tag, query)``; the main thread replies, then calls ``query.drop()``."""

        def enqueue(query: zenoh.Query) -> None:
            size = 0 if query.payload is None else len(query.payload)
            if size > self.max_payload:
                query.reply_err(f"payload of {size} bytes exceeds the {self.max_payload}-byte cap".encode())
            self._put(tag, query, size, self.max_payload)

        return session.declare_queryable(key, enqueue)

    def query(self, session: zenoh.Session, key: str, tag: str, timeout: float = 2.0) -> None:
        """Ask ``key`` without waiting: each successful reply arrives later as ``(tag, reply)``."""

        def enqueue(reply: zenoh.Reply) -> None:
            if reply.ok is not None:
                self._put(tag, reply.ok, len(reply.ok.payload), self.max_payload)

        session.get(key, handler=enqueue, timeout=timeout)

    def get(self, timeout: float):
        """Next ``(tag, item)``, or ``None`` after ``timeout`` seconds."""
        try:
            tag, item, size = self._queue.get(timeout=max(timeout, 0.0))
        except queue.Empty:
            return None
        with self._lock:
            self.queued_bytes -= size
        return tag, item

    def counters(self) -> dict:
        return {"inbox_dropped": self.dropped, "inbox_oversize": self.oversize,
                "inbox_oversize_by_tag": dict(self.oversize_by_tag), "inbox_received_by_tag": dict(self.received_by_tag)}


class RejectCounter:
    """Counts rejected payloads per kind (e.g. the key they came on) and logs the first one of each kind,
    so a flood of garbage costs one log line per kind instead of one per message. At most ``max_kinds`` kinds
    are told apart; rejects of any further kind are counted together under ``OTHER`` (one more log line), so a
    flood over ever new keys keeps the counter, the stats reply and the log bounded."""

    #: the kind the rejects beyond ``max_kinds`` distinct kinds are counted under
    OTHER = "(other kinds)"

    def __init__(self, logger: logging.Logger, service: str, max_kinds: int = 64):
        self.logger = logger
        self.service = service
        self.max_kinds = max_kinds
        self.counts: Counter[str] = Counter()

    def reject(self, kind: str, error: Exception) -> None:
        if kind not in self.counts and len(self.counts) >= self.max_kinds:
            kind = self.OTHER
        self.counts[kind] += 1
        if self.counts[kind] == 1:
            self.logger.warning(
                "%s rejected a payload on %s (further ones only counted): %s", self.service, kind, error
            )

    @property
    def total(self) -> int:
        return sum(self.counts.values())

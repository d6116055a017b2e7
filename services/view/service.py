"""View process: a web page on loopback that draws every robot live, fed by the bus only.

    main(conf, host="127.0.0.1", port=8080, default_course="default", stop=stop, log=log)

It subscribes to ``mimic/*/mocap/pose``, ``mimic/*/events``, ``mimic/*/cmd/mode``, ``mimic/*/policy/belief``
and the liveliness tokens ``mimic/*/alive/*``, and nothing else: it declares no token, queryable or publisher.
It asks each plant whose token it sees (at once for those alive when it starts) for its latest episode so far
(``mimic/<robot>/plant/history``: one robot per question, as the router lets a view ask each plant of its own
keys only) and draws that in its place, so a view started (or restarted) mid-episode shows the episode's trail and
marks from its first step.
One thread drains the inbox (decode, validate, ``ViewState``); malformed messages are counted per key and
dropped. The page (``GET /``, one HTML file with its script) follows ``GET /events``, server-sent events of
what changed since the page's last update, ten times a second at most (a stream's first event is everything, marked
``full``: a page whose stream reconnected replaces what it holds); ``GET /stats`` has the counters.

``replay_main`` serves instead the player of one recording (services/view/replay.py), with no bus. A live page
plays a recording dropped on it: it posts the file to ``POST /replay?name=X.mcap``, which answers what
``GET /replay`` would for that file (422 saying why for a file that is not a readable recording), and the page
leaves the live stream for the player.

The page is served at once; the bus is joined by a thread that keeps trying (every ``CONNECT_SECONDS``) while no
router answers, saying so on stderr and in the page's status line (``bus`` in the events and ``/stats``).
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import io
import json
import logging
import queue
import threading
import time
from collections import Counter
from importlib import resources

import uvicorn
import zenoh
from fastapi import FastAPI, HTTPException, Request
from fastapi.responses import HTMLResponse, StreamingResponse

from services.courses import default_names, load_course, shipped_course
from services.security.auth import BusAuth
from services.view.replay import ReplayError, replay_of
from services.view.state import ViewState
from services.zenoh_util import Inbox, OBSERVED, decode_observed, RejectCounter, client_config
from shared import keys, messages
from shared.course import Course

#: seconds between two updates of a page
UPDATE_PERIOD = 0.1
#: pages followed at once; one more gets 503
MAX_PAGES = 16
#: seconds one attempt to reach the router may take before the view says so and tries again
CONNECT_SECONDS = 3.0
#: the largest recording a page may post (``POST /replay``)
MAX_POSTED_BYTES = 256 << 20
#: seconds the plants may take to answer ``plant/history``
HISTORY_SECONDS = 3.0
#: the messages a ``plant/history`` reply holds, by its encoding
HISTORY_TYPES = {messages.encoding_of(message_type): message_type for message_type in (messages.Pose, messages.Event)}


def course_named(default_course: str, name: str) -> Course | None:
    """The course a robot's reset names: a shipped one, or the view's own ``--course`` (a course file given to the
    view is opened; a path that arrives over the bus is not)."""
    if name in default_names(default_course):
        return _own_course(default_course)
    return shipped_course(name)


#: the view's own ``--course``, read once (only that one setting is cached: names from the bus are not)
_own_course = functools.cache(load_course)


class LiveView:
    """The view's state behind one lock, fed from the inbox thread and read by the pages' event streams."""

    def __init__(self, default_course: str, log: logging.Logger):
        self.state = ViewState(functools.partial(course_named, default_course), default_course)
        self.lock = threading.Lock()
        self.rejects = RejectCounter(log, "view")
        self.received: Counter[str] = Counter()
        self.pages = 0
        #: what the page's status line says about the bus, and whether it is live (else the page shows a banner)
        self.bus = "connecting to the router…"
        self.bus_live = False
        #: robots whose plant token came (from Zenoh's threads): the bus thread asks each for its history
        self.plants_seen: queue.SimpleQueue[str] = queue.SimpleQueue()

    def handle(self, tag: str, key: str, payload: bytes) -> None:
        message = decode_observed(tag, key, payload, self.rejects, self.received)
        if message is None:
            return
        with self.lock:
            getattr(self.state, f"on_{'command' if tag == 'cmd' else tag}")(message)

    def handle_history(self, key: str, encoding: str, payload: bytes) -> None:
        """One reply to ``plant/history``: a message of a plant's latest episode (its reset, a pose or an event)."""
        try:
            message_type = HISTORY_TYPES.get(encoding)
            if message_type is None:
                raise messages.MessageError(f"encoding {encoding!r} is none of {sorted(HISTORY_TYPES)}")
            message = messages.decode_on(key, payload, message_type)
        except messages.MessageError as error:
            self.rejects.reject(key, error)
            return
        self.received["history"] += 1
        with self.lock:
            (self.state.on_pose if isinstance(message, messages.Pose) else self.state.on_event)(message)

    def handle_alive(self, key: str, alive: bool) -> None:
        try:
            robot, service = keys.robot_of(key), keys.service_of_alive(key)
        except ValueError as error:
            self.rejects.reject(key, error)
            return
        self.received["alive"] += 1
        with self.lock:
            self.state.on_alive(robot, service, alive)
        if alive and service == "plant":
            self.plants_seen.put(robot)

    def changes_since(self, version: int) -> tuple[int, dict | None]:
        with self.lock:
            return self.state.changes_since(version)

    def stats(self) -> dict:
        return {"service": "view", "received": dict(self.received), "rejected": dict(self.rejects.counts),
                "rejected_total": self.rejects.total, "pages": self.pages, "bus": self.bus, "bus_live": self.bus_live,
                "robots": len(self.state.robots), "robots_over_limit": self.state.robots_over_limit}


def build_app(view: LiveView, inbox: Inbox | None = None, replay: dict | None = None) -> FastAPI:
    """The page, its event stream and the counters; with ``replay`` (services/view/replay.py) also ``GET /replay``,
    which turns the page into the player of that recording."""
    app = FastAPI(title="mimic view", docs_url=None, redoc_url=None, openapi_url=None)
    page = resources.files("services.view").joinpath("index.html").read_text()

    @app.get("/", response_class=HTMLResponse)
    def index() -> str:
        return page

    @app.get("/replay")
    def recording() -> dict:
        if replay is None:
            raise HTTPException(404, "the view is live: no recording to replay")
        return replay

    @app.post("/replay")
    async def posted_recording(request: Request, name: str = "dropped.mcap") -> dict:
        if int(request.headers.get("content-length") or 0) > MAX_POSTED_BYTES:
            raise HTTPException(413, f"a recording of at most {MAX_POSTED_BYTES >> 20} MiB can be posted")
        data = bytearray()
        async for chunk in request.stream():
            data += chunk
            if len(data) > MAX_POSTED_BYTES:
                raise HTTPException(413, f"a recording of at most {MAX_POSTED_BYTES >> 20} MiB can be posted")
        name = name.replace("\\", "/").rsplit("/", 1)[-1][:200] or "dropped.mcap"
        try:  # parsing is CPU work: off the event loop
            return await asyncio.to_thread(replay_of, io.BytesIO(bytes(data)), name, view.state.course_of,
                                           view.state.default_course)
        except ReplayError as error:
            raise HTTPException(422, str(error)) from None

    @app.get("/stats")
    def stats() -> dict:
        return view.stats() | ({} if inbox is None else inbox.counters())

    @app.get("/events")
    async def events() -> StreamingResponse:
        if view.pages >= MAX_PAGES:
            raise HTTPException(503, f"at most {MAX_PAGES} pages follow the view at once")
        view.pages += 1

        async def stream():
            version, bus = 0, None
            try:
                while True:
                    version, update = view.changes_since(version)
                    if view.bus != bus:
                        bus = view.bus
                        update = (update or {}) | {"bus": bus, "bus_live": view.bus_live}
                    if update is not None:
                        yield f"data: {json.dumps(update, separators=(',', ':'))}\n\n"
                    else:
                        yield ": idle\n\n"  # a comment: finds a closed page
                    await asyncio.sleep(UPDATE_PERIOD)
            finally:
                view.pages -= 1

        return StreamingResponse(stream(), media_type="text/event-stream", headers={"Cache-Control": "no-store"})

    return app


def _follow_bus(view: LiveView, inbox: Inbox, endpoints: list[str], auth: BusAuth | None, stop: threading.Event,
                log: logging.Logger) -> None:
    """Join the bus (trying again while no router answers), subscribe, and drain the inbox until ``stop``."""
    where = ", ".join(endpoints)
    attempts = 0
    while not stop.is_set():
        try:
            session = zenoh.open(client_config(endpoints, wait_seconds=CONNECT_SECONDS, auth=auth))
            break
        except zenoh.ZError as error:
            attempts += 1
            view.bus = f"no router answers on {where} (tried {attempts}×, trying again)"
            if attempts == 1:
                log.warning("cannot reach a router on %s (%s); trying again every %.0f s", where, error,
                            CONNECT_SECONDS)
            stop.wait(0.5)
    else:
        return
    with session:
        subscribers = [inbox.subscribe(session, key, tag) for tag, (key, _) in OBSERVED.items()]

        def on_alive(sample: zenoh.Sample) -> None:
            view.handle_alive(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)

        subscribers.append(session.liveliness().declare_subscriber(keys.alive_key(keys.ANY_ROBOT, "*"), on_alive,
                                                                   history=True))
        log.info("view on the bus of %s", where)
        checked = 0.0
        while not stop.is_set():
            if time.monotonic() - checked > 1.0:  # is the router still there? (the session reconnects by itself)
                checked = time.monotonic()
                view.bus_live = bool(list(session.info.routers_zid()))
                view.bus = f"live on {where}" if view.bus_live else f"router on {where} lost, reconnecting…"
            while not view.plants_seen.empty():
                _ask_history(session, view, view.plants_seen.get(), log)
            item = inbox.get(timeout=0.1)
            if item is not None:
                tag, sample = item
                view.handle(tag, str(sample.key_expr), sample.payload.to_bytes())
        for subscriber in subscribers:
            subscriber.undeclare()


def _ask_history(session: zenoh.Session, view: LiveView, robot: str, log: logging.Logger) -> None:
    """Draw ``robot``'s latest episode so far, as its plant answers ``plant/history`` (a pose seen already is
    drawn once)."""
    before = view.received["history"]
    for reply in session.get(keys.history_key(robot), consolidation=zenoh.ConsolidationMode.NONE,
                             timeout=HISTORY_SECONDS):
        if reply.ok is not None:
            view.handle_history(str(reply.ok.key_expr), str(reply.ok.encoding), reply.ok.payload.to_bytes())
    log.info("%s's latest episode so far: %d messages", robot, view.received["history"] - before)


class _Server(uvicorn.Server):
    """uvicorn's server without its own signal handling: the process's ``stop`` event (``stop_on_signals``) ends it,
    where uvicorn's would raise the signal again once stopped (a second SIGTERM: exit 143 instead of 0)."""

    @contextlib.contextmanager
    def capture_signals(self):
        yield


def _serve(app: FastAPI, host: str, port: int, stop: threading.Event) -> None:
    server = _Server(uvicorn.Config(app, host=host, port=port, log_level="warning", timeout_graceful_shutdown=1))
    threading.Thread(target=lambda: (stop.wait(), setattr(server, "should_exit", True)), daemon=True).start()
    server.run()


def replay_main(replay: dict, host: str, port: int, default_course: str, stop: threading.Event,
                log: logging.Logger) -> None:
    """Serve the player of one recording (``load_replay``) on ``host:port`` until ``stop`` is set; no bus."""
    view = LiveView(default_course, log)
    view.bus = f"replaying {replay['file']}"
    log.info("view of %s (%d frames) on http://%s:%d/", replay["file"], len(replay["frames"]), host, port)
    try:
        _serve(build_app(view, replay=replay), host, port, stop)
    finally:
        stop.set()
    log.info("view stopped")


def main(endpoints: list[str], auth: BusAuth | None, host: str, port: int, default_course: str,
         stop: threading.Event, log: logging.Logger) -> None:
    """Serve the page on ``host:port`` until ``stop`` is set, fed by the bus of the router on ``endpoints``
    (``auth``: this process's bus identity, None: its environment's)."""
    view = LiveView(default_course, log)
    inbox = Inbox()
    bus = threading.Thread(target=_follow_bus, args=(view, inbox, endpoints, auth, stop, log), name="view-bus",
                           daemon=True)
    bus.start()
    log.info("view on http://%s:%d/", host, port)
    try:
        _serve(build_app(view, inbox), host, port, stop)
    finally:
        stop.set()
        bus.join(CONNECT_SECONDS + 2)
    log.info("view stopped")

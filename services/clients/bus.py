"""Drive and watch robots over the bus: reset a plant, follow one episode to its outcome, record demonstrations.

    with zenoh.open(client_config([endpoint])) as session:
        log = run_episode(session, "hex1", course="default", seed=3)     # reset, then every message of the episode
        log.outcome.kind, log.poses[-1], log.commands                    # "goal", the final pose, what was sent
        results = record_demonstrations(session, "hex1", "default", seeds=[0, 1, 2])

An episode is followed by its id (the plant's reset reply names it, shared/messages.py), so nothing of the
previous or the next episode is ever mixed in, and the next reset may follow an outcome at once.
"""

from __future__ import annotations

import contextlib
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import zenoh

from services.zenoh_util import Inbox, query_json
from shared import keys, messages
from shared.episodes import EpisodeTracker

_TYPES = {"mocap/pose": messages.Pose, "cmd/mode": messages.ModeCommand, "events": messages.Event,
          "policy/belief": messages.Belief}


@dataclass
class EpisodeLog:
    """Every valid message of one episode seen on the bus, in arrival order per kind."""

    robot: str
    reset: messages.ResetReply
    poses: list[messages.Pose] = field(default_factory=list)
    commands: list[messages.ModeCommand] = field(default_factory=list)
    beliefs: list[messages.Belief] = field(default_factory=list)
    events: list[messages.Event] = field(default_factory=list)
    outcome: messages.Event | None = None
    #: follows the episode from its reset reply: its outcome counts only at its final pose (shared/episodes.py)
    tracker: EpisodeTracker = field(default_factory=EpisodeTracker)

    def __post_init__(self) -> None:
        first = self.reset.pose
        self.tracker.on_event(messages.Event(robot=self.robot, episode=first.episode, seq=0, stamp=first.stamp,
                                             kind=messages.EventKind.RESET, detail={}))
        self.tracker.observe(first)

    @property
    def episode(self) -> str:
        return self.reset.pose.episode

    @property
    def takeover(self) -> messages.Event | None:
        """The plant's ``takeover`` event of a supervised episode (the policy handed the robot over), if any."""
        return next((event for event in self.events if event.kind == "takeover"), None)

    def steps_by(self, source: str) -> int:
        """Executed steps commanded by ``source`` ("operator" or "policy"), from the plant's own account."""
        return sum(pose.source == source for pose in self.measured_poses()[1:])

    def measured_poses(self) -> list[messages.Pose]:
        """One pose per seq (re-publications dropped), in order."""
        by_seq: dict[int, messages.Pose] = {}
        for pose in self.poses:
            by_seq.setdefault(pose.seq, pose)
        return [by_seq[seq] for seq in sorted(by_seq)]


class EpisodeLost(RuntimeError):
    """The episode will not end well: a service it needs went away (its liveliness token was dropped: the plant
    will never end it, the logger lost its file), no plant answered its reset (``episode`` ""), or nothing is
    heard of the robot. ``service`` is the one to wait for before trying again."""

    def __init__(self, robot: str, episode: str, service: str = "plant", what: str = "went away"):
        super().__init__(f"the {service} of {robot} {what}" + (f" during episode {episode}" if episode else ""))
        self.episode = episode
        self.service = service


def reset(session: zenoh.Session, robot: str, course: str, start=None, seed: int | None = None,
          timeout: float = 10.0, supervised: bool = False) -> messages.ResetReply:
    """Start an episode on ``robot``'s plant; RuntimeError with the plant's reason when it refuses, ``EpisodeLost``
    when no plant answers (none runs, or it died with the query: wait for it and ask again)."""
    request = messages.encode(messages.ResetRequest(course=course, start=None if start is None else tuple(start),
                                                    seed=seed, supervised=supervised))
    replies = list(session.get(keys.reset_key(robot), payload=request, timeout=timeout))
    if not replies:
        raise EpisodeLost(robot, "", "plant", f"did not answer the reset within {timeout:.0f} s")
    if replies[0].ok is None:
        reason = replies[0].err.payload.to_bytes().decode(errors="replace")
        raise RuntimeError(f"reset of {robot} failed: {reason}")
    return messages.decode(replies[0].ok.payload.to_bytes(), messages.ResetReply)


def run_episode(session: zenoh.Session, robot: str, course: str, start=None, seed: int | None = None,
                timeout: float = 120.0, supervised: bool = False, needs: tuple[str, ...] = ("plant",),
                stall_seconds: float = 15.0, with_beliefs: bool = True) -> EpisodeLog:
    """Reset ``robot`` and collect its episode's messages until the outcome; ``EpisodeLost`` when one of the
    services it ``needs`` goes away meanwhile, or nothing is heard of the robot for ``stall_seconds`` (a plant
    re-publishes its pose at a fixed rate: silence means it is unreachable even if its token was not seen to go);
    RuntimeError after ``timeout``. A command lost on the way costs a watchdog period, not the episode: the driver
    sends it again (shared/episodes.py). ``with_beliefs=False`` leaves the policy's beliefs out (the largest
    messages, for a caller that needs only what the robot did)."""
    inbox = Inbox()  # woken by each message, no polling: a fleet runs one of these per robot
    watched = inbox.watch(session, keys.alive_key(robot, "*"), "alive")
    if with_beliefs:  # one subscription: Zenoh keeps the arrival order within it, so the final pose comes first
        subscribers = [inbox.subscribe(session, f"{keys.ROOT}/{robot}/**", "bus")]
    else:  # the beliefs are not even sent here; what the robot did is in its commands, poses and outcome
        subscribers = [inbox.subscribe(session, make_key(robot), "bus")
                       for make_key in (keys.pose_key, keys.cmd_key, keys.events_key)]
    try:
        log = EpisodeLog(robot, reset(session, robot, course, start, seed, supervised=supervised))
        log.poses.append(log.reset.pose)
        deadline = time.monotonic() + timeout
        heard = time.monotonic()
        while log.outcome is None:
            now = time.monotonic()
            if now > deadline:
                raise RuntimeError(f"episode {log.episode} of {robot} did not end within {timeout:.0f} s")
            if now - heard > stall_seconds:
                raise EpisodeLost(robot, log.episode, "plant", f"was silent for {stall_seconds:.0f} s")
            item = inbox.get(timeout=min(deadline, heard + stall_seconds) - now + 0.001)
            if item is None:
                continue
            tag, sample = item
            if tag == "alive":
                service = keys.service_of_alive(str(sample.key_expr))
                if sample.kind == zenoh.SampleKind.DELETE and service in needs:
                    raise EpisodeLost(robot, log.episode, service)
                continue
            heard = time.monotonic()
            _collect(log, str(sample.key_expr), sample.payload.to_bytes())
        return log
    finally:
        for entity in (watched, *subscribers):
            entity.undeclare()


def _collect(log: EpisodeLog, key: str, payload: bytes) -> None:
    message_type = _TYPES.get(key.removeprefix(f"{keys.ROOT}/{log.robot}/"))
    if message_type is None:
        return
    try:
        message = messages.decode(payload, message_type)
    except messages.MessageError:
        return  # not ours to judge: the services count what they reject
    if message.episode != log.episode:
        return
    if isinstance(message, messages.Pose):
        log.poses.append(message)
        log.tracker.observe(message)
    elif isinstance(message, messages.ModeCommand):
        log.commands.append(message)
    elif isinstance(message, messages.Belief):
        log.beliefs.append(message)
    else:
        log.events.append(message)
        if message.kind != "reset":  # the tracker started from the reset reply
            log.tracker.on_event(message)
    if log.outcome is None and not log.tracker.running:
        log.outcome = log.tracker.outcome


def _progress_bar(done: int, total: int, note: str) -> None:
    """A bar redrawn in place on a terminal; a line per finished demonstration anywhere else (a log file)."""
    if not sys.stderr.isatty():
        if note:  # (done, total, "") announces the next demonstration; a line says how the last one ended
            sys.stderr.write(f"recording: {done}/{total} demonstrations, the last: {note}\n")
            sys.stderr.flush()
        return
    width = 30
    filled = width * done // max(total, 1)
    sys.stderr.write(f"\rrecording [{'#' * filled}{'.' * (width - filled)}] {done}/{total} {note:<12}")
    if done == total:
        sys.stderr.write("\n")
    sys.stderr.flush()


#: the services a demonstration needs from its reset to its outcome: one that goes away loses it
RECORDING_NEEDS = ("plant", "logger", "teleop")


def record_demonstrations(session: zenoh.Session, robot: str, course: str, seeds: list[int], timeout: float = 300.0,
                          progress: Callable[[int, int, str], None] | None = _progress_bar,
                          restart_timeout: float = 60.0) -> list[dict]:
    """One demonstration per seed, back to back (the teleop drives, the logger records); returns
    ``{seed, episode, outcome, steps, lost}`` per demonstration, ``lost`` naming the episodes of that seed one of
    the ``RECORDING_NEEDS`` went away during: the seed is demonstrated again once it is back (within
    ``restart_timeout``)."""
    results = []
    for i, seed in enumerate(seeds):
        if progress:
            progress(i, len(seeds), "")
        lost: list[str] = []

        def note_lost(error: EpisodeLost) -> None:
            if error.episode:  # "" : its reset went unanswered, so no episode began
                lost.append(error.episode)

        log = run_episode_until_done(session, robot, course, seed=seed, timeout=timeout, needs=RECORDING_NEEDS,
                                     restart_timeout=restart_timeout, on_lost=note_lost)
        results.append({"seed": seed, "episode": log.episode, "outcome": log.outcome.kind,
                        "steps": int(log.outcome.detail.get("steps", 0)), "lost": lost})
        if progress:
            progress(i + 1, len(seeds), log.outcome.kind)
    return results


def run_episode_until_done(session: zenoh.Session, robot: str, course: str, *, attempts: int = 3,
                           restart_timeout: float = 60.0, on_lost: Callable[[EpisodeLost], None] | None = None,
                           **episode) -> EpisodeLog:
    """``run_episode`` again (same start and seed) each time it is lost, once the service it lost is back, at most
    ``attempts`` times in all; ``on_lost`` hears of each loss. The last loss is raised."""
    if attempts < 1:
        raise ValueError(f"attempts must be at least 1, got {attempts}")
    for attempt in range(attempts):
        try:
            return run_episode(session, robot, course, **episode)
        except EpisodeLost as error:
            if on_lost is not None:
                on_lost(error)
            if attempt == attempts - 1:
                raise
            wait_for_service(session, robot, error.service, restart_timeout)


def wait_for_service(session: zenoh.Session, robot: str, service: str, timeout: float) -> None:
    """Block until ``robot``'s ``service`` token is declared again (a supervisor restarting it); RuntimeError after
    ``timeout``."""
    deadline = time.monotonic() + timeout
    while not any(reply.ok is not None
                  for reply in session.liveliness().get(keys.alive_key(robot, service), timeout=1.0)):
        if time.monotonic() > deadline:
            raise RuntimeError(f"no {service} of {robot} came back within {timeout:.0f} s")
        time.sleep(0.2)


def logger_listing(session: zenoh.Session, timeout: float = 2.0, required: bool = False) -> list[dict]:
    """Every recording the loggers on the bus list (``mimic/demos``): its metadata (robot, course, seed, ...), id,
    path and whether it is complete. A logger reads its files on its first listing, which can take seconds on a
    busy machine: ``required`` waits up to ``timeout`` for the answers and raises RuntimeError when none came."""
    replies = query_json(session, keys.DEMOS_KEY, timeout=timeout)
    if required and not replies:
        raise RuntimeError(f"no logger listed its recordings within {timeout:.0f} s (mimic/demos)")
    return [entry for reply in replies for entry in reply]


def recorded_seeds(listing: list[dict], robot: str, course: str) -> set[int]:
    """The plant seeds ``robot``'s demonstrations of ``course`` were made with, from a listing (the logger's
    ``logger_listing`` or the trainer's ``GET /v1/demos``); episodes a policy drove (trials, supervised ones: they
    start where they were told) are not counted."""
    return {int(entry["seed"]) for entry in listing if entry.get("robot") == robot and entry.get("course") == course
            and str(entry.get("seed", "")).isdigit() and entry.get("kind", "demonstration") == "demonstration"
            and "policy" not in entry.get("operator", "") and entry.get("supervised") != "true"}


def locate_files(session: zenoh.Session, robot: str, results: list[dict], timeout: float = 10.0) -> None:
    """Add each demonstration's ``file`` (and ``id``) from the logger's ``mimic/demos`` listing, waiting until the
    logger has closed them all (``None`` for one it never finished)."""
    deadline = time.monotonic() + timeout
    while True:
        listing = logger_listing(session)
        by_episode = {entry.get("episode"): entry for entry in listing
                      if entry.get("robot") == robot and entry.get("complete") is True}
        for result in results:
            entry = by_episode.get(result["episode"])
            result["file"], result["id"] = (entry["path"], entry["id"]) if entry else (None, None)
        if all(result["file"] for result in results) or time.monotonic() > deadline:
            return
        time.sleep(0.2)


def wait_for_policy_model(session: zenoh.Session, robot: str, model_id: str, timeout: float = 60.0) -> None:
    """Block until the policy serving ``robot`` says it runs ``model_id``; RuntimeError after ``timeout``."""
    deadline = time.monotonic() + timeout
    while True:
        replies = query_json(session, keys.stats_key(robot, "policy"))
        if any(reply.get("model_id") == model_id for reply in replies):
            return
        if time.monotonic() > deadline:
            raise RuntimeError(f"the policy did not load model {model_id} within {timeout:.0f} s: {replies}")
        time.sleep(0.2)


@contextlib.contextmanager
def serve_bundle(session: zenoh.Session, model_id: str, blob: bytes):
    """Publish a model bundle fitted outside the trainer the way the trainer does: put it on
    ``mimic/models/<id>`` and answer queries for it and for ``mimic/models/latest`` while the block runs (a
    policy whose subscription had not reached the router at the put asks for it)."""
    announcement = messages.encode(messages.ModelAnnouncement(model_id=model_id, created=time.time(), schema="bundle",
                                                              size=len(blob)))

    def answer(query: zenoh.Query) -> None:
        for key in (keys.LATEST_MODEL_KEY, keys.model_key(model_id)):
            if query.key_expr.intersects(zenoh.KeyExpr(key)):
                query.reply(key, blob, attachment=announcement)

    queryable = session.declare_queryable(keys.MODELS_PATTERN, answer)
    try:
        session.put(keys.model_key(model_id), blob, attachment=announcement)
        yield
    finally:
        queryable.undeclare()

"""Policy process: imitates the demonstrations on every robot it is asked to drive, one policy per robot.

    mimic/models/*        -> a trained HybridModel (blob + ModelAnnouncement attachment); a bad one is counted
                             as rejected and the current model kept. At start-up (and every few seconds while
                             it has none) it asks the trainer's queryable for ``mimic/models/latest``.
    mimic/*/events        -> ``reset``: a new episode; the robot's policy restarts at the episode's first pose
                             (goal/collision/help/timeout end it)
    mimic/*/mocap/pose    -> for each new measurement (a new ``seq``: the plant's fixed-rate re-publication of an
                             unchanged pose keeps its seq and is ignored) of a running episode, one decision:
                             mimic/<robot>/policy/belief (Belief) and mimic/<robot>/cmd/mode (source=policy)

Which policy drives a robot: ``policy_map`` ("hex2=bayes,hex3=knn") names it per robot, ``policy`` is the kind
for every other robot seen on the bus ("off": drive only the mapped ones). A decision of -1 (call for help) is
sent as the mode -1 command, which makes the plant end the run with a ``help`` event; the robot then gets no
more commands until its next reset.

The three arrive on one subscription (``mimic/**``) so their order is kept, and decisions are taken per batch of
samples that arrived together: a pose whose outcome event is already queued gets no command. A pose answered just
before its outcome arrives still gets one (the plant ignores it: no episode is running). Each episode's filter is
seeded with the seed of its reset, so an episode can be replayed in-process (services/experiment/offline.py).

Hot swap: a new model is used from each robot's next reset on; an episode in progress keeps the model it started
with (a filter's particles and mode history belong to the model that produced them). Swaps happen between
messages, so no step is dropped. The KNN/GMM baselines are fitted, when some robot needs them, on the same
demonstrations as the model: the ids in the trainer's model record ``<model_dir>/<model_id>.json``.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import zenoh

from services.policy.policies import POLICY_KINDS, BayesConfig, PolicyDecision, TrainedPolicies
from services.zenoh_util import Inbox, declare_stats
from shared import demos, keys, messages
from shared.models import HybridModel

OFF = "off"
#: seconds between queries for the latest model while the service has none
MODEL_QUERY_PERIOD = 2.0


def parse_policy_map(text: str) -> dict[str, str]:
    """``"hex1=bayes, hex2=knn"`` -> ``{"hex1": "bayes", "hex2": "knn"}``; ValueError naming a bad entry."""
    mapping: dict[str, str] = {}
    for item in (part.strip() for part in text.split(",")):
        if not item:
            continue
        robot, sep, kind = (piece.strip() for piece in item.partition("="))
        if not sep or kind not in POLICY_KINDS:
            raise ValueError(f"policy map entry {item!r}: expected '<robot>=<kind>' with kind in {POLICY_KINDS}")
        mapping[keys.validate_robot(robot)] = kind
    return mapping


def model_demonstrations(model_id: str, model_dir: Path, data_dir: Path) -> list[tuple[np.ndarray, np.ndarray]]:
    """The (Z, C) pairs of the demonstrations the trainer fitted ``model_id`` on (ids from its model record,
    files from the data directory); ValueError when the record or a file is missing."""
    from services.trainer.schemas import ModelPublic
    from services.trainer.store import DemoCatalog

    record_path = Path(model_dir) / f"{model_id}.json"
    try:
        record = ModelPublic.model_validate_json(record_path.read_bytes())
    except (OSError, ValueError) as error:
        raise ValueError(f"no readable model record {record_path}: {error}") from None
    found = DemoCatalog(Path(data_dir)).scan()
    missing = [demo_id for demo_id in record.demos if demo_id not in found]
    if missing:
        raise ValueError(f"model {model_id}: demonstration(s) {missing} not under {data_dir}")
    pairs = []
    for demo_id in record.demos:
        demo = demos.read_demo(found[demo_id][0])
        pairs.append((demo.Z, demo.C))
    return pairs


@dataclass
class LoadedModel:
    model_id: str
    policies: TrainedPolicies


class RobotState:
    """One robot's episode: its policy (and the model it came from) and the last measurement answered."""

    def __init__(self, robot: str, kind: str):
        self.robot = robot
        self.kind = kind
        self.policy = None
        self.model_id: str | None = None
        self.active = False
        self.episode_first_seq = 0
        self.episode_seed: int | None = None
        self.answered_seq = 0
        self.latest: messages.Pose | None = None


class PolicyService:
    """All decisions of the policy process; the Zenoh loop in ``main`` only feeds it decoded messages."""

    def __init__(self, default_kind: str, policy_map: dict[str, str], config: BayesConfig,
                 load_demonstrations: Callable[[str], list[tuple[np.ndarray, np.ndarray]]], log: logging.Logger):
        """``load_demonstrations(model_id)`` gives the (Z, C) pairs a model was fitted on, for the baselines
        (``model_demonstrations`` bound to the model and data directories)."""
        if default_kind not in (*POLICY_KINDS, OFF):
            raise ValueError(f"policy must be one of {(*POLICY_KINDS, OFF)}, got {default_kind!r}")
        self.default_kind = default_kind
        self.policy_map = dict(policy_map)
        self.config = config
        self.load_demonstrations = load_demonstrations
        self.log = log
        self.current: LoadedModel | None = None
        self.robots: dict[str, RobotState] = {}
        self.counters: Counter[str] = Counter()
        self.rejects = messages.RejectCounter(log, "policy")
        self.seq = 0

    # ------------------------------------------------------------------ models
    def on_model(self, key: str, payload: bytes, attachment: bytes | None) -> list:
        """Validate and load a model blob; returns the messages of episodes it could start (see ``_start``)."""
        try:
            if attachment is None:
                raise ValueError("model sample has no ModelAnnouncement attachment")
            announcement = messages.decode(attachment, messages.ModelAnnouncement)
            if announcement.size != len(payload):
                raise ValueError(f"announced {announcement.size} bytes, got {len(payload)}")
            if self.current is not None and announcement.model_id == self.current.model_id:
                return []
            model = HybridModel.from_bytes(payload)
            if model.n_dims_ != 3:
                raise ValueError(f"model has {model.n_dims_} state dimensions, expected 3 (x, y, θ)")
            policies = TrainedPolicies(model, [], config=self.config)
            if any(kind in ("knn", "gmm") for kind in self._kinds_in_use()):
                policies.demonstrations = self.load_demonstrations(announcement.model_id)
                for kind in {"knn", "gmm"} & set(self._kinds_in_use()):
                    policies.baseline(kind)
        except ValueError as error:  # MessageError, a malformed blob, missing demonstrations
            self.counters["models_rejected"] += 1
            self.rejects.reject(key, error)
            return []
        self.current = LoadedModel(announcement.model_id, policies)
        self.counters["models_loaded"] += 1
        self.log.info("model %s loaded (modes %s); new episodes use it", announcement.model_id, model.modes_.tolist())
        out = []
        for state in self.robots.values():  # episodes that waited for a model start at their current pose
            pose = state.latest
            if state.active and state.policy is None and pose is not None and pose.seq >= state.episode_first_seq:
                out += self._decide(state, pose)
        return out

    def _kinds_in_use(self) -> list[str]:
        return [*self.policy_map.values(), self.default_kind]

    # ------------------------------------------------------------------ robots
    def _state(self, robot: str) -> RobotState | None:
        kind = self.policy_map.get(robot, self.default_kind)
        if kind == OFF:
            return None
        if robot not in self.robots:
            self.robots[robot] = RobotState(robot, kind)
        return self.robots[robot]

    def on_event(self, event: messages.Event) -> list:
        state = self._state(event.robot)
        if state is None:
            return []
        if event.kind == "reset":
            state.active = True
            state.policy = None
            state.episode_first_seq = int(event.detail.get("pose_seq", 0))
            seed = event.detail.get("seed")
            state.episode_seed = seed if isinstance(seed, int) and not isinstance(seed, bool) else None
            self.counters["episodes"] += 1
            if state.latest is not None and state.latest.seq >= state.episode_first_seq:
                return self.on_pose(state.latest)  # the first pose overtook the reset event
        elif event.kind in messages.TERMINAL_EVENT_KINDS:
            state.active = False
        return []

    def on_pose(self, pose: messages.Pose, decide: bool = True) -> list:
        """Messages to publish for this pose: ``[Belief, ModeCommand]`` for a new measurement of a running
        episode, else nothing; ``decide=False`` only notes it (a final pose, its outcome already received)."""
        state = self._state(pose.robot)
        if state is None:
            return []
        state.latest = pose
        if not decide or not state.active or pose.seq <= state.answered_seq or pose.seq < state.episode_first_seq:
            return []
        return self._decide(state, pose)

    def _decide(self, state: RobotState, pose: messages.Pose) -> list:
        z = (pose.x, pose.y, pose.theta)
        if state.policy is None:
            if self.current is None:
                self.counters["waiting_for_model"] += 1
                return []
            state.policy = self.current.policies.make(state.kind)
            state.model_id = self.current.model_id
            # seeded by the episode's plant seed (else BayesConfig.seed), so an episode can be replayed offline
            state.policy.reset(z, self.current.policies.initial_mode, seed=state.episode_seed)
        state.answered_seq = pose.seq
        decision: PolicyDecision = state.policy.act(z)
        self.counters["decisions"] += 1
        if decision.help:
            self.counters["help"] += 1
            state.active = False
            self.log.info("%s (%s): call for help at pose %d (majority %.2f)", state.robot, state.kind, pose.seq,
                          decision.majority)
        self.seq += 1
        now = time.time()
        belief = messages.Belief(state.robot, self.seq, now, decision.probabilities, decision.likeliest,
                                 decision.mean, decision.spread)
        command = messages.ModeCommand(state.robot, self.seq, now, decision.mode, "policy")
        return [belief, command]

    def stats(self) -> dict:
        return {
            "service": "policy",
            "model_id": self.current.model_id if self.current else None,
            "counters": dict(self.counters),
            "rejected": dict(self.rejects.counts),
            "rejected_total": self.rejects.total,
            "robots": {robot: {"kind": s.kind, "active": s.active, "model_id": s.model_id}
                       for robot, s in self.robots.items()},
        }


def _decode_on(key: str, payload: bytes, message_type):
    """Decode a per-robot message and check that its robot is the one in the key."""
    message = messages.decode(payload, message_type)
    if keys.robot_of(key) != message.robot:
        raise messages.MessageError(f"robot {message.robot!r} does not match key {key!r}")
    return message


def _query_latest(session: zenoh.Session, service: PolicyService) -> list:
    out = []
    for reply in session.get(keys.LATEST_MODEL_KEY, timeout=1.0):
        if reply.ok is not None:
            attachment = reply.ok.attachment.to_bytes() if reply.ok.attachment is not None else None
            out += service.on_model(str(reply.ok.key_expr), reply.ok.payload.to_bytes(), attachment)
    return out


def _route(key: str) -> str | None:
    """What a key on ``mimic/**`` carries for the policy: "model", "pose", "event", or None (anything else,
    e.g. its own commands and beliefs); ValueError for a per-robot key with a bad robot id."""
    if key.startswith(f"{keys.ROOT}/models/"):
        return "model"
    robot = keys.robot_of(key)
    return {keys.pose_key(robot): "pose", keys.events_key(robot): "event"}.get(key)


def handle_batch(service: PolicyService, batch: list) -> list:
    """Process the samples that arrived together, in order, and return what to publish.

    Decisions wait until the end of the batch, on each robot's newest pose: a pose followed in the batch by its
    episode's outcome is the final one and gets no command (a stray command could otherwise reach the plant
    after the next reset). A reset first lets the held pose through (it may be the new episode's first pose).
    """
    out: list = []
    held: dict[str, messages.Pose] = {}
    for sample in batch:
        key = str(sample.key_expr)
        try:
            kind = _route(key)
            if kind == "model":
                attachment = sample.attachment.to_bytes() if sample.attachment is not None else None
                out += service.on_model(key, sample.payload.to_bytes(), attachment)
            elif kind == "pose":
                pose = _decode_on(key, sample.payload.to_bytes(), messages.Pose)
                held[pose.robot] = pose
            elif kind == "event":
                event = _decode_on(key, sample.payload.to_bytes(), messages.Event)
                if event.robot in held:
                    out += service.on_pose(held.pop(event.robot), decide=event.kind == "reset")
                out += service.on_event(event)
        except ValueError as error:  # MessageError, a bad key, a policy refusing its input
            service.rejects.reject(key, error)
    for pose in held.values():
        try:
            out += service.on_pose(pose)
        except ValueError as error:
            service.rejects.reject(keys.pose_key(pose.robot), error)
    return out


def main(conf: zenoh.Config, robot: str, stop: threading.Event, log: logging.Logger, service: PolicyService) -> None:
    """Serve until ``stop`` is set; ``robot`` names the stats queryable and the liveliness token (every mapped
    robot gets a token too)."""
    inbox = Inbox()
    with zenoh.open(conf) as session:
        publishers: dict[tuple[str, str], zenoh.Publisher] = {}

        def publish(message) -> None:
            make_key = keys.belief_key if isinstance(message, messages.Belief) else keys.cmd_key
            slot = (message.robot, type(message).__name__)
            if slot not in publishers:
                publishers[slot] = session.declare_publisher(make_key(message.robot),
                                                             encoding=messages.encoding_of(type(message)))
            publishers[slot].put(messages.encode(message))

        # one subscription for models, poses and events: Zenoh keeps the arrival order within a subscription
        # only, and a pose must not be taken for a new step after its episode's outcome
        subscriber = inbox.subscribe(session, f"{keys.ROOT}/**", "bus")
        stats = declare_stats(session, keys.stats_key(robot, "policy"), lambda: service.stats() | {"inbox_dropped": inbox.dropped})
        tokens = [session.liveliness().declare_token(keys.alive_key(name, "policy"))
                  for name in dict.fromkeys([robot, *service.policy_map])]
        log.info("policy up: %s for unlisted robots, map %s", service.default_kind, service.policy_map or "{}")
        next_query = time.monotonic()
        try:
            while not stop.is_set():
                if service.current is None and time.monotonic() >= next_query:
                    for message in _query_latest(session, service):
                        publish(message)
                    next_query = time.monotonic() + MODEL_QUERY_PERIOD
                item = inbox.get(timeout=0.2)
                batch = []
                while item is not None:
                    batch.append(item[1])
                    item = inbox.get(timeout=0.0)
                for message in handle_batch(service, batch):
                    publish(message)
        finally:
            for token in tokens:
                token.undeclare()
            for entity in (subscriber, stats, *publishers.values()):
                entity.undeclare()
    log.info("policy stopped")

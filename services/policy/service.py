"""Policy process: imitates the demonstrations on every robot it is asked to drive, one policy per robot.

    mimic/models/*        -> a model bundle (shared/bundle.py: the Bayesian model and the KNN, GMM and BC
                             baselines, + ModelAnnouncement attachment) signed by the trainer
                             (services/security/signing.py), on its own subscription capped at the bundle size;
                             a bad one is counted as rejected and the current model kept. Models only move
                             forward: one whose signed sequence number is not larger than the current model's (an
                             old signed model sent again) is refused and counted (``models_not_newer``); going back
                             is the trainer's signed rollback, a newer signature of the older bundle
                             (``models_rolled_back``). A model that cannot drive the robot (its dimensions are not
                             the pose's, its modes lack a gait height the episode's course needs, or its policy
                             fails on the robot's poses) is refused (``models_unfit``, ``stats()["models_refused"]``
                             says why) at load or at the first pose it fails on; the model before it drives on, and
                             with none the episode's policy calls for help once, so the episode ends. At start-up
                             (and every few seconds while it has none) it asks the trainer's queryable for
                             ``mimic/models/latest``.
    mimic/*/events        -> ``reset``: a new episode; the robot's policy restarts at the episode's first pose
                             (goal/collision/help/timeout end it); ``watchdog`` at the pose it answered last:
                             that command was lost, it is sent again. A Bayesian policy's step guard
                             (shared/guard.py) needs the course's map: when an episode on a course it has no map
                             of starts its policy, the process asks the plant (``mimic/<robot>/plant/course``, a
                             ``CourseMap``); with no answer the episode runs without the guard (counted:
                             ``course_maps_missing``); a step the guard turned aside counts as ``steps_turned_aside``
    mimic/*/mocap/pose    -> for each pose the robot's episode tracker says is due (shared/episodes.py: a pose of
                             the running episode not answered yet), one decision: mimic/<robot>/policy/belief
                             (Belief) and mimic/<robot>/cmd/mode (source=policy), both naming the episode and pose

Which policy drives a robot: ``policy_map`` ("hex2=bayes,hex3=knn") names it per robot, ``policy`` is the kind
for every other robot seen on the bus ("off": drive only the mapped ones). A decision of -1 (call for help) is
sent as the mode -1 command, which makes the plant end the run with a ``help`` event; the robot then gets no
more commands until its next reset.

Decisions are taken per batch of samples that arrived together, on each robot's newest pose after the batch's
events: a pose whose outcome event is already queued gets no command. A pose answered just before its outcome
arrives still gets one (the plant ignores it: that episode has ended). Each episode's filter is seeded with the
seed of its reset, so an episode can be replayed in-process (services/experiment/offline.py).

Fleet: with a ``worker_id`` the process is one policy worker of several (README "The bus"). It declares the token
``mimic/fleet/policy/<worker>``, watches the others' and drives only the robots rendezvous hashing
(shared/fleet.py) gives it among the live workers it sees; a robot that leaves its share is forgotten at once (so
two workers never keep answering one robot), and one that joins it is driven from its next pose (the plant's
``plant/episode`` answer, as for a restarted policy). When a worker dies, its token goes and the survivors take its
robots; a new worker learns the live set before it subscribes to any pose.

Hot swap: a new model is used from each robot's next reset on; an episode in progress keeps the model it started
with (a filter's particles and mode history belong to the model that produced them). Swaps happen between
messages, so no step is dropped. Every policy kind comes out of the bundle ready to run: the process needs
nothing but the bus (no data directory, no fitting).
"""

from __future__ import annotations

import functools
import logging
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass

import zenoh

from shared.policy import POLICY_KINDS, BayesConfig, EpisodePolicy, PolicyDecision, TrainedPolicies
from services.security.signing import MAX_SIGNED_BYTES, ModelVerifier
from services.zenoh_util import Inbox, RejectCounter, declare_stats, message_publisher
from shared import fleet, gait, keys, messages
from shared.bundle import ModelBundle
from shared.course import Course
from shared.episodes import EpisodeTracker
from shared.robot import HEXAPOD, RobotSpec

OFF = "off"
#: seconds between queries for the latest model while the service has none
MODEL_QUERY_PERIOD = 2.0
#: seconds a plant has to answer for its course's map
COURSE_QUERY_TIMEOUT = 1.0
#: payload bytes the inbox may hold: a few of the largest bundles besides the bus messages
INBOX_BYTES = 4 * MAX_SIGNED_BYTES
#: refused model ids remembered (and their reasons), so a refused model sent again is not loaded again
MAX_REFUSED_MODELS = 64


def unfit_reason(bundle: ModelBundle, course: Course | None, robot: RobotSpec = HEXAPOD) -> str | None:
    """Why a model cannot drive ``robot`` (the description its plant's reset event names) on ``course`` (None: it
    can): the model is for another robot, or its modes have no gait of a height the course's route needs (a model
    that knows only the high gait can never pass under an overhead obstacle the route ducks under)."""
    if bundle.robot != robot:
        return f"the model is for another robot ({bundle.robot.describe()}); the plant runs {robot.describe()}"
    if course is None or not robot.step_guard:
        return None
    modes = [int(m) for m in bundle.model.modes_]
    missing = sorted({point.height for point in course.route} - {gait.height_of(m) for m in modes})
    if missing:
        return (f"course {course.name!r} needs the {' and '.join(missing)} gait on its route; the model knows the "
                f"modes {modes} only")
    return None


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


@dataclass
class LoadedModel:
    model_id: str
    policies: TrainedPolicies
    #: the sequence number signed with it (None: unsigned, not ordered)
    sequence: int | None = None


class RobotState:
    """One robot's episodes (its tracker), the policy of the running one and the model it came from."""

    def __init__(self, robot: str, kind: str):
        self.robot = robot
        self.kind = kind
        self.tracker = EpisodeTracker()
        #: the running episode's policy (shared/policy/episode.py), from the model ``model_id``
        self.episode: EpisodePolicy | None = None
        self.model_id: str | None = None
        #: a due pose that came while no model was loaded: answered as soon as one is
        self.waiting: messages.Pose | None = None
        #: the policy called for help in the running episode: it answers no more of its poses (in a supervised
        #: episode the operator drives on, shared/messages.py ResetRequest)
        self.handed_over = False
        #: the episode last asked of the plant (a pose past the start of an episode whose reset was never seen)
        self.asked: str | None = None
        #: the maps of the courses its plant ran episodes on, by the course its reset names
        self.maps: dict[str, Course] = {}
        #: the robot its plant runs (the latest reset event's description; an event without one: the hexapod)
        self.robot_spec: RobotSpec = HEXAPOD


class PolicyService:
    """All decisions of the policy process; the Zenoh loop in ``main`` only feeds it decoded messages."""

    def __init__(self, default_kind: str, policy_map: dict[str, str], config: BayesConfig, log: logging.Logger,
                 *, verifier: ModelVerifier, pinned_model: str | None = None, max_robots: int = 256,
                 worker_id: str | None = None):
        """``verifier``: opens signed model blobs (services/security/signing.py); a blob it refuses is counted and
        the current model kept. ``pinned_model``: drive with this model id only (ignore every other
        announcement), e.g. to evaluate a model trained earlier; None follows the newest model. ``max_robots``:
        robots not in the map that it follows at most (a pose for one more is counted and ignored), so its state
        stays bounded. ``worker_id``: drive only this worker's share of the robots (see the module docstring);
        None: every robot."""
        self.verifier = verifier
        self.max_robots = max_robots
        if default_kind not in (*POLICY_KINDS, OFF):
            raise ValueError(f"policy must be one of {(*POLICY_KINDS, OFF)}, got {default_kind!r}")
        self.default_kind = default_kind
        self.policy_map = dict(policy_map)
        self.config = config
        self.log = log
        self.pinned_model = None if pinned_model is None else keys.validate_id(pinned_model, "model id")
        self.current: LoadedModel | None = None
        #: the model loaded before the current one: it drives on when the current one turns out unfit
        self.previous: LoadedModel | None = None
        #: model id -> why it was refused as unfit for the robots (not loaded again)
        self.refused_models: dict[str, str] = {}
        self.robots: dict[str, RobotState] = {}
        self.counters: Counter[str] = Counter()
        self.rejects = RejectCounter(log, "policy")
        self.seq = 0
        #: robots whose plant to ask for the running episode (``join``): this process started, or restarted,
        #: mid-episode; the main loop asks and drains it
        self.lookups: list[str] = []
        self.worker_id = None if worker_id is None else keys.validate_id(worker_id, "worker id")
        #: the live workers this one sees, itself included
        self.workers: set[str] = set() if worker_id is None else {worker_id}
        #: decisions per robot
        self.served: Counter[str] = Counter()
        #: asks a robot's plant for its course's map (``plant/course``), None when nothing answers; main sets it
        self.fetch_course: Callable[[str], messages.CourseMap | None] | None = None

    # ------------------------------------------------------------------ fleet
    def on_worker(self, worker: str, alive: bool) -> None:
        """A worker's token appeared or went; robots no longer in this worker's share are forgotten."""
        if self.worker_id is None or worker == self.worker_id:
            return
        if alive == (worker in self.workers):
            return
        (self.workers.add if alive else self.workers.discard)(worker)
        self.counters["workers_joined" if alive else "workers_left"] += 1
        for robot in [robot for robot in self.robots if not self._ours(robot)]:
            del self.robots[robot]
            self.counters["robots_handed_over"] += 1

    def _ours(self, robot: str) -> bool:
        return self.worker_id is None or fleet.owner(robot, self.workers) == self.worker_id

    # ------------------------------------------------------------------ models
    def on_model(self, key: str, payload: bytes, attachment: bytes | None) -> list:
        """Validate and load a model bundle; returns the messages of episodes that were waiting for a model."""
        try:
            if attachment is None:
                raise ValueError("model sample has no ModelAnnouncement attachment")
            announcement = messages.decode(attachment, messages.ModelAnnouncement)
            if announcement.size != len(payload):  # the size of the signed blob
                raise ValueError(f"announced {announcement.size} bytes, got {len(payload)}")
            if self.current is not None and announcement.model_id == self.current.model_id:
                return []
            if self.pinned_model is not None and announcement.model_id != self.pinned_model:
                self.counters["models_not_pinned"] += 1
                return []
            if announcement.model_id in self.refused_models:
                self.counters["models_refused_again"] += 1
                return []
            opened = self.verifier.open(announcement.model_id, payload)
            if self.current is not None and self.current.sequence is not None and (
                    opened.sequence is None or opened.sequence <= self.current.sequence):
                self.counters["models_not_newer"] += 1
                raise ValueError(f"model {announcement.model_id} (sequence {opened.sequence}) is not newer than the "
                                 f"current model {self.current.model_id} (sequence {self.current.sequence}): an old "
                                 f"model sent again is refused (the trainer's rollback signs it anew)")
            bundle = ModelBundle.from_bytes(opened.bundle)
        except ValueError as error:  # SignatureError, MessageError, a malformed, oversize or older bundle
            self.counters["models_rejected"] += 1
            self.rejects.reject(key, error)
            return []
        reason = next(filter(None, (unfit_reason(bundle, course, state.robot_spec) for state in self.robots.values()
                                    for course in (*state.maps.values(), None))), None)
        if reason is not None:
            return self._refuse_model(announcement.model_id, reason)
        self.previous = self.current
        self.current = LoadedModel(announcement.model_id, TrainedPolicies(bundle, config=self.config), opened.sequence)
        self.counters["models_loaded"] += 1
        if opened.rollback_of is not None:
            self.counters["models_rolled_back"] += 1
        self.log.info("model %s loaded (modes %s, %d demonstrations%s); new episodes use it", announcement.model_id,
                      bundle.model.modes_.tolist(), len(bundle.lineage.demos),
                      "" if opened.rollback_of is None else f", a rollback of {opened.rollback_of}")
        out = []
        for state in self.robots.values():  # episodes that waited for a model start at their due pose
            pose, state.waiting = state.waiting, None
            if pose is not None and state.tracker.running and state.tracker.is_current(pose.episode):
                out += self._decide(state, pose)
        return out

    def _refuse_model(self, model_id: str, reason: str) -> list:
        """``model_id`` cannot drive the robots: never load it again, fall back to the model before it if it was
        the current one, and answer the poses that waited for a model with a call for help when none is left."""
        self.counters["models_unfit"] += 1
        self.log.warning("model %s refused: %s", model_id, reason)
        if len(self.refused_models) >= MAX_REFUSED_MODELS:
            del self.refused_models[next(iter(self.refused_models))]
        self.refused_models[model_id] = reason
        if self.current is not None and self.current.model_id == model_id:
            self.current, self.previous = self.previous, None
            if self.current is not None:
                self.log.info("model %s drives on", self.current.model_id)
        out = []
        if self.current is None:
            for state in self.robots.values():
                pose, state.waiting = state.waiting, None
                if pose is not None and state.tracker.running and state.tracker.is_current(pose.episode):
                    out += self._help_without_model(state, pose)
        return out

    def _help_without_model(self, state: RobotState, pose: messages.Pose) -> list:
        """Call for help once on ``pose``: no usable model is left to drive its episode (the plant ends it)."""
        state.episode, state.handed_over = None, True
        self.counters["help_without_usable_model"] += 1
        self.seq += 1
        command = messages.ModeCommand(robot=state.robot, episode=pose.episode, pose_seq=pose.seq, seq=self.seq,
                                       stamp=time.time(), mode=gait.HELP, source=messages.CommandSource.POLICY)
        state.tracker.sent(command)
        return [command]

    # ------------------------------------------------------------------ robots
    def _state(self, robot: str) -> RobotState | None:
        kind = self.policy_map.get(robot, self.default_kind)
        if kind == OFF or not self._ours(robot):
            return None
        if robot not in self.robots:
            if robot not in self.policy_map and len(self.robots) >= self.max_robots:
                self.counters["robots_over_limit"] += 1  # e.g. a flood of poses for ever new robot ids
                return None
            self.robots[robot] = RobotState(robot, kind)
        return self.robots[robot]

    def on_event(self, event: messages.Event) -> list:
        """Follow a plant event; a reset starts the robot's next episode with a fresh policy (and may release
        its first pose, which then gets its decision)."""
        state = self._state(event.robot)
        if state is None:
            return []
        if state.tracker.on_event(event) is None:
            again = state.tracker.lost_command(event)
            if again is None:
                return []
            self.counters["commands_sent_again"] += 1
            return [again]
        state.episode, state.waiting, state.handed_over = None, None, False
        state.robot_spec = HEXAPOD if event.robot_spec is None else RobotSpec.from_dict(event.robot_spec)
        self.counters["episodes"] += 1
        first = state.tracker.release_held()
        return [] if first is None else self._decide(state, first)

    def on_pose(self, pose: messages.Pose) -> list:
        """``[Belief, ModeCommand]`` when ``pose`` is due (a pose of the running episode not answered yet)."""
        state = self._state(pose.robot)
        if state is None:
            return []
        if state.handed_over:
            state.tracker.observe(pose)  # the operator drives on: the tracker still sees the episode end
            return []
        if not state.tracker.on_pose(pose):
            unknown = not state.tracker.is_current(pose.episode) and not state.tracker.is_past(pose.episode)
            if unknown and state.asked != pose.episode:
                # its reset went by before this process listened (at any pose, the first one too): ask the plant
                state.asked = pose.episode
                self.lookups.append(pose.robot)
            return []
        return self._decide(state, pose)

    def _course_map(self, state: RobotState) -> Course | None:
        """The map of the running episode's course for the Bayesian policy's step guard: asked of the plant once
        per course; None (counted) when the plant does not answer with that course's map."""
        if state.kind != "bayes" or self.config.guard is None or self.fetch_course is None:
            return None
        name = state.tracker.current.course
        if name not in state.maps:
            try:
                answer = self.fetch_course(state.robot)
                if answer is None or answer.course != name:
                    raise ValueError(f"the plant answered no map of course {name!r}")
                state.maps[name] = Course.from_dict(answer.layout)
            except ValueError as error:  # MessageError, a malformed course
                self.counters["course_maps_missing"] += 1
                self.rejects.reject(keys.course_key(state.robot), error)
                return None
            self.counters["course_maps_loaded"] += 1
        return state.maps[name]

    def join(self, reset: messages.Event) -> list:
        """Join a running episode from the reset event its plant answered (``plant/episode``), then answer the
        pose that was waiting; anything but the reset of the episode asked about is refused."""
        state = self.robots.get(reset.robot)
        if reset.kind != "reset" or state is None or state.asked != reset.episode:
            raise ValueError(f"plant/episode answered {reset.kind} of {reset.robot}/{reset.episode}, not the reset "
                             f"of an episode asked about")
        if state.tracker.is_current(reset.episode):
            return []  # its reset event came by meanwhile
        self.counters["joined_mid_episode"] += 1
        return self.on_event(reset)

    def _decide(self, state: RobotState, pose: messages.Pose) -> list:
        if state.episode is None:
            if self.current is None:
                self.counters["waiting_for_model"] += 1
                state.waiting = pose
                return []
            course = self._course_map(state) if state.robot_spec.step_guard else None
            state.model_id = self.current.model_id
            reason = unfit_reason(self.current.policies.bundle, course, state.robot_spec)
            if reason is not None:
                return self._unfit_for(state, pose, reason)
            # seeded by the episode's plant seed (else BayesConfig.seed), so an episode can be replayed offline
            state.episode = EpisodePolicy(self.current.policies.make(state.kind),
                                          initial_mode=self.current.policies.initial_mode,
                                          seed=state.tracker.current.seed, course=course)
        try:
            decision: PolicyDecision | None = state.episode.on_pose(
                seq=pose.seq, measurement=state.robot_spec.state_of_pose(pose.measurement, pose.state),
                measured_seq=pose.measured_seq, mode=pose.mode)
        except ValueError as error:  # the model fails on this robot (its pose, the mode it stands in)
            return self._unfit_for(state, pose, str(error))
        if decision is None:  # a policy starts from a measurement of where the robot is
            self.counters["no_measurement_to_start_from"] += 1
            return []
        self.counters["decisions"] += 1
        self.served[state.robot] += 1
        if decision.help:
            state.handed_over = True
            self.counters["help"] += 1
            self.log.info("%s (%s): call for help at pose %d of %s (%s, agreement %.2f)", state.robot, state.kind,
                          pose.seq, pose.episode, decision.help_reason, decision.agreement)
        elif state.kind == "bayes" and decision.mode != decision.likeliest:
            self.counters["steps_turned_aside"] += 1  # the step guard took another mode than the likeliest
        self.seq += 1
        now = time.time()
        spec = state.robot_spec
        belief = messages.Belief(robot=state.robot, episode=pose.episode, pose_seq=pose.seq, seq=self.seq, stamp=now,
                                 mode_probabilities=decision.probabilities, likeliest_mode=decision.likeliest,
                                 mean=spec.pose_of_state(decision.mean), spread=spec.pose_of_state(decision.spread),
                                 model_id=state.model_id,
                                 particles=tuple(map(spec.pose_of_state, _particle_sample(state.episode.policy))))
        command = messages.ModeCommand(robot=state.robot, episode=pose.episode, pose_seq=pose.seq, seq=self.seq,
                                       stamp=now, mode=decision.mode, source=messages.CommandSource.POLICY)
        state.tracker.sent(command)
        return [belief, command]

    def _unfit_for(self, state: RobotState, pose: messages.Pose, reason: str) -> list:
        """The model of ``state``'s episode failed on its robot: refuse it, and drive the episode on from ``pose``
        with the model before it (or call for help when none is left)."""
        failed, state.episode = state.model_id, None
        out = self._refuse_model(failed, f"on {state.robot}'s episode {pose.episode}: {reason}")
        if self.current is None or self.current.model_id == failed:
            return out + self._help_without_model(state, pose)
        return out + self._decide(state, pose)

    def stats(self) -> dict:
        return {
            "service": "policy",
            "model_id": self.current.model_id if self.current else None,
            "pinned_model": self.pinned_model,
            "model_sequence": self.current.sequence if self.current else None,
            "models_refused": dict(self.refused_models),
            "worker": self.worker_id,
            "workers": sorted(self.workers),
            "served": dict(self.served),
            "counters": dict(self.counters),
            "rejected": dict(self.rejects.counts),
            "rejected_total": self.rejects.total,
            "robots": {robot: {"kind": s.kind, "active": s.tracker.running, "model_id": s.model_id,
                               "episode": None if s.tracker.current is None else s.tracker.current.id}
                       for robot, s in self.robots.items()},
        }


def _particle_sample(policy) -> tuple:
    """Every k-th particle of a Bayesian policy, at most ``MAX_BELIEF_PARTICLES`` of them, for viewers and
    recordings; the baselines have none."""
    cloud = getattr(policy, "particles", None)
    if cloud is None:
        return ()
    step = -(-len(cloud) // messages.MAX_BELIEF_PARTICLES)
    return tuple(map(tuple, cloud[::step].tolist()))


def _query_model(session: zenoh.Session, service: PolicyService) -> list:
    """Ask the trainer's queryable for the pinned model, or the latest one."""
    key = keys.LATEST_MODEL_KEY if service.pinned_model is None else keys.model_key(service.pinned_model)
    out = []
    for reply in session.get(key, timeout=1.0):
        if reply.ok is not None:
            attachment = reply.ok.attachment.to_bytes() if reply.ok.attachment is not None else None
            out += service.on_model(str(reply.ok.key_expr), reply.ok.payload.to_bytes(), attachment)
    return out


def _fetch_course(session: zenoh.Session, robot: str) -> messages.CourseMap | None:
    """Ask ``robot``'s plant for the map of its course (``plant/course``); None when no plant answers."""
    try:
        for reply in session.get(keys.course_key(robot), timeout=COURSE_QUERY_TIMEOUT):
            if reply.ok is not None:
                return messages.decode_on(str(reply.ok.key_expr), reply.ok.payload.to_bytes(), messages.CourseMap)
    except zenoh.ZError as error:  # a failed query is a missing map (counted), not a dead policy
        raise ValueError(f"asking for the map of {robot}'s course failed: {error}") from None
    return None


def _route(key: str) -> str | None:
    """What a key reaching the policy carries: "model", "pose", "event", "episode" (a plant's answer to
    ``plant/episode``), "worker" (a worker's token declared or undeclared), or None (a key it does not act on);
    ValueError for a per-robot key with a bad robot id."""
    if key.startswith(f"{keys.ROOT}/models/"):
        return "model"
    if key.startswith(keys.worker_key("*").removesuffix("*")):
        return "worker"
    robot = keys.robot_of(key)
    return {keys.pose_key(robot): "pose", keys.events_key(robot): "event", keys.episode_key(robot): "episode"}.get(key)


def handle_batch(service: PolicyService, batch: list) -> list:
    """Process the samples that arrived together, in order, and return what to publish.

    Events and models are handled as they come; each robot's newest pose waits until the end of the batch, so
    a pose followed in the batch by its episode's outcome is not answered (it was the final one), and a pose
    that overtook its episode's reset is answered after it.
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
                pose = messages.decode_on(key, sample.payload.to_bytes(), messages.Pose)
                held[pose.robot] = pose
            elif kind == "event":
                out += service.on_event(messages.decode_on(key, sample.payload.to_bytes(), messages.Event))
            elif kind == "episode":
                out += service.join(messages.decode_on(key, sample.payload.to_bytes(), messages.Event))
            elif kind == "worker":
                service.on_worker(keys.worker_of(key), sample.kind == zenoh.SampleKind.PUT)
        except ValueError as error:  # MessageError, a bad key, a policy refusing its input
            service.rejects.reject(key, error)
    for pose in held.values():
        try:
            out += service.on_pose(pose)
        except ValueError as error:
            service.rejects.reject(keys.pose_key(pose.robot), error)
    return out


def _join_fleet(session: zenoh.Session, service: PolicyService, inbox: Inbox) -> list:
    """Declare this worker's token, learn the live workers (before any pose is subscribed to, so a new worker never
    drives a robot its owner still drives) and follow their tokens through the inbox; returns what to undeclare."""
    watcher = inbox.watch(session, keys.worker_key("*"), "bus")
    token = session.liveliness().declare_token(keys.worker_key(service.worker_id))
    for reply in session.liveliness().get(keys.worker_key("*"), timeout=1.0):
        if reply.ok is not None:
            service.on_worker(keys.worker_of(str(reply.ok.key_expr)), alive=True)
    service.log.info("worker %s joins the fleet %s", service.worker_id, sorted(service.workers))
    return [token, watcher]


def main(conf: zenoh.Config, robot: str, stop: threading.Event, log: logging.Logger, service: PolicyService) -> None:
    """Serve until ``stop`` is set; ``robot`` names the stats queryable and the liveliness token (every mapped
    robot gets a token too)."""
    inbox = Inbox(max_bytes=INBOX_BYTES)
    with zenoh.open(conf) as session:
        service.fetch_course = functools.partial(_fetch_course, session)
        publishers: dict[tuple[str, str], zenoh.Publisher] = {}

        def publish(message) -> None:
            make_key = keys.belief_key if isinstance(message, messages.Belief) else keys.cmd_key
            slot = (message.robot, type(message).__name__)
            if slot not in publishers:
                publishers[slot] = message_publisher(session, make_key(message.robot), type(message))
            publishers[slot].put(messages.encode(message))

        fleet_entities = [] if service.worker_id is None else _join_fleet(session, service, inbox)
        # only the poses and the plants' events (not every message on the bus: in a fleet, the other workers'
        # beliefs would be most of it). Their order does not matter: a pose that comes after its episode's
        # outcome is not answered (shared/episodes.py). Models, far bigger than any message, come under the
        # bundle cap instead of the message cap.
        models = inbox.subscribe(session, keys.MODELS_PATTERN, "model", max_payload=MAX_SIGNED_BYTES)
        poses = inbox.subscribe(session, keys.pose_key(keys.ANY_ROBOT), "bus")
        events = inbox.subscribe(session, keys.events_key(keys.ANY_ROBOT), "bus")
        stats = declare_stats(session, keys.stats_key(robot, "policy"), service.stats, inbox)
        tokens = [session.liveliness().declare_token(keys.alive_key(name, "policy"))
                  for name in dict.fromkeys([robot, *service.policy_map])]
        log.info("policy up: %s for unlisted robots, map %s", service.default_kind, service.policy_map or "{}")
        next_query = time.monotonic()
        try:
            while not stop.is_set():
                if service.current is None and time.monotonic() >= next_query:
                    for message in _query_model(session, service):
                        publish(message)
                    next_query = time.monotonic() + MODEL_QUERY_PERIOD
                item = inbox.get(timeout=0.2)
                batch = []
                while item is not None:
                    batch.append(item[1])
                    item = inbox.get(timeout=0.0)
                for message in handle_batch(service, batch):
                    publish(message)
                for lookup in service.lookups:  # the plants' answers arrive in the inbox
                    inbox.query(session, keys.episode_key(lookup), "bus")
                service.lookups.clear()
        finally:
            for token in tokens:
                token.undeclare()
            for entity in (models, poses, events, stats, *fleet_entities, *publishers.values()):
                entity.undeclare()
    log.info("policy stopped")

"""The policy service's model loading: models only move forward (a replayed older signed model is refused, a signed
rollback is taken), and a model that cannot drive the robot is refused at load or at first use, the model before it
driving on (or, with none, the episode's policy calling for help once)."""

import logging

import numpy as np
import pytest

from shared.policy import BayesConfig
from services.policy.service import PolicyService, unfit_reason
from services.security.signing import ModelSigner, ModelVerifier, generate_key_pair
from shared import gait, messages, pipe, training
from shared.bundle import fit_bundle
from shared.robot import HEXAPOD, PIPE

ROBOT = "hex9"


@pytest.fixture(scope="module")
def good(default_policies):
    """The bundle of three expert demonstrations of the default course: it knows both gait heights."""
    return default_policies.bundle


@pytest.fixture(scope="module")
def high_only(demos):
    """A bundle fitted on demonstrations that walk straight in the high gait only (modes [HS]): it can never duck
    under the default course's pipe rack."""
    rng = np.random.default_rng(0)
    pairs = []
    for Z, _ in demos.pairs:
        path = [np.asarray(Z[0], dtype=float)]
        for _ in range(12):
            path.append(gait.nominal_pose(path[-1], gait.HS) + rng.normal(0.0, [0.005, 0.005, 0.01]))
        pairs.append((np.array(path[:12]), np.full(12, gait.HS)))
    bundle = fit_bundle(pairs, training.resolve_params({}), ["a", "b", "c"])
    assert bundle.model.modes_.tolist() == [gait.HS]
    return bundle


@pytest.fixture(scope="module")
def keys_pair():
    private, public = generate_key_pair()
    return ModelSigner(private), ModelVerifier(public)


def _announced(model_id: str, blob: bytes) -> bytes:
    return messages.encode(messages.ModelAnnouncement(model_id=model_id, created=1.0, schema="test", size=len(blob)))


def _offer(service: PolicyService, model_id: str, blob: bytes) -> list:
    return service.on_model(f"mimic/models/{model_id}", blob, _announced(model_id, blob))


def _service(verifier: ModelVerifier, course=None) -> PolicyService:
    service = PolicyService("bayes", {}, BayesConfig(), logging.getLogger("test.models"), verifier=verifier)
    service.fetch_course = None if course is None else (
        lambda robot: messages.CourseMap(robot=robot, course="default", layout=course.to_dict()))
    return service


def _pose(seq, z, episode, mode=gait.HS):
    return messages.Pose(robot=ROBOT, episode=episode, seq=seq, stamp=1.0 + seq, x=float(z[0]), y=float(z[1]),
                         theta=float(z[2]), measured_seq=seq, height=gait.height_of(mode), mode=mode,
                         source="" if seq == 0 else "policy")


def _start(service: PolicyService, episode: str, z) -> list:
    service.on_event(messages.Event(robot=ROBOT, episode=episode, seq=1, stamp=1.0, kind="reset",
                                    detail={"seed": 5, "course": "default"}))
    return service.on_pose(_pose(0, z, episode))


def test_an_old_signed_model_sent_again_is_refused_and_a_signed_rollback_is_taken(good, demos, keys_pair):
    signer, verifier = keys_pair
    service = _service(verifier)
    blob = good.to_bytes()
    old, new = signer.sign("m-old", blob, sequence=10), signer.sign("m-new", blob, sequence=20)
    _offer(service, "m-old", old)
    _offer(service, "m-new", new)
    assert service.stats()["model_id"] == "m-new" and service.stats()["model_sequence"] == 20
    assert _offer(service, "m-old", old) == []  # the replay: a valid signature, but older
    stats = service.stats()
    assert stats["model_id"] == "m-new" and stats["counters"]["models_not_newer"] == 1
    assert stats["counters"]["models_rejected"] == 1 and stats["counters"]["models_loaded"] == 2
    Z, _ = demos.pairs[0]
    assert [type(m).__name__ for m in _start(service, "p-1", Z[0])] == ["Belief", "ModeCommand"]
    assert service.stats()["robots"][ROBOT]["model_id"] == "m-new"  # the robot drives on with the newer
    # the trainer's rollback: the old bundle signed anew, with a higher sequence, naming what it undoes
    _offer(service, "m-old", signer.sign("m-old", blob, sequence=30, rollback_of="m-new"))
    stats = service.stats()
    assert stats["model_id"] == "m-old" and stats["counters"]["models_rolled_back"] == 1
    _start(service, "p-2", Z[0])
    assert service.stats()["robots"][ROBOT]["model_id"] == "m-old"
    assert _offer(service, "m-new", new) == [] and service.stats()["model_id"] == "m-old"  # nor forward by replay


def test_a_model_whose_modes_lack_a_gait_the_course_needs_is_refused_at_load(good, high_only, demos, course):
    service = _service(ModelVerifier(None, allow_unsigned=True), course)
    _offer(service, "m-good", good.to_bytes())
    Z, _ = demos.pairs[0]
    _start(service, "p-1", Z[0])  # the plant's map of the course is known from here on
    assert _offer(service, "m-high", high_only.to_bytes()) == []
    stats = service.stats()
    assert stats["model_id"] == "m-good" and stats["counters"]["models_unfit"] == 1
    assert "needs the low gait" in stats["models_refused"]["m-high"]
    assert [type(m).__name__ for m in _start(service, "p-2", Z[0])] == ["Belief", "ModeCommand"]
    assert service.stats()["robots"][ROBOT]["model_id"] == "m-good"
    _offer(service, "m-high", high_only.to_bytes())
    assert service.counters["models_refused_again"] == 1 and service.stats()["model_id"] == "m-good"


@pytest.mark.parametrize("found_by", ["course map", "pose mode"])
def test_an_unfit_model_found_at_first_use_gives_way_to_the_previous_one_or_calls_for_help_once(
        good, high_only, demos, course, found_by):
    """``course map``: the map of the episode's course comes with its first pose; ``pose mode``: no map, and the
    policy joins the episode at a pose the robot reached in the low gait, which the model does not know."""
    Z, _ = demos.pairs[0]

    def first_pose(service, episode):
        service.on_event(messages.Event(robot=ROBOT, episode=episode, seq=1, stamp=1.0, kind="reset",
                                        detail={"seed": 5, "course": "default"}))
        if found_by == "course map":
            return service.on_pose(_pose(0, Z[0], episode))
        return service.on_pose(_pose(3, Z[3], episode, mode=gait.LS))

    alone = _service(ModelVerifier(None, allow_unsigned=True), course if found_by == "course map" else None)
    _offer(alone, "m-high", high_only.to_bytes())  # no map known yet: nothing says it is unfit
    assert alone.stats()["model_id"] == "m-high"
    sent = first_pose(alone, "p-1")
    assert [(type(m).__name__, m.mode) for m in sent] == [("ModeCommand", gait.HELP)]  # the episode ends
    assert first_pose(alone, "p-1") == [] and alone.counters["help_without_usable_model"] == 1
    assert alone.stats()["model_id"] is None and "m-high" in alone.stats()["models_refused"]

    backed = _service(ModelVerifier(None, allow_unsigned=True), course if found_by == "course map" else None)
    _offer(backed, "m-good", good.to_bytes())
    _offer(backed, "m-high", high_only.to_bytes())
    sent = first_pose(backed, "p-1")
    assert [type(m).__name__ for m in sent] == ["Belief", "ModeCommand"] and sent[1].mode != gait.HELP
    assert backed.stats()["model_id"] == "m-good" and backed.stats()["robots"][ROBOT]["model_id"] == "m-good"
    assert backed.counters["models_unfit"] == 1


def test_unfit_reason_names_what_disagrees(good, high_only, course):
    assert unfit_reason(good, course) is None and unfit_reason(high_only, None) is None
    assert unfit_reason(high_only, course) == ("course 'default' needs the low gait on its route; the model knows "
                                               "the modes [1] only")


@pytest.fixture(scope="module")
def pipe_bundle():
    """A bundle of three pipe-robot demonstrations (shared/pipe.py), fitted for the pipe's description."""
    demos = pipe.generate_demonstrations(n_demos=3, n_steps=30, rng=np.random.default_rng(0))
    return fit_bundle(demos, training.resolve_params({}, robot=PIPE), ["p-a", "p-b", "p-c"], robot=PIPE)


def test_a_model_for_another_robot_is_refused_at_load_and_at_first_use(good, pipe_bundle, demos):
    assert pipe_bundle.robot == PIPE and unfit_reason(pipe_bundle, None, PIPE) is None
    assert unfit_reason(pipe_bundle, None) == ("the model is for another robot (pipe: state (x m), modes FAST=1, "
                                               "SLOW=2); the plant runs hexapod: state (x m, y m, theta rad), modes "
                                               "HS=1, HR=2, HF=3, LS=4, LF=5, LR=6")
    assert "the plant runs pipe" in unfit_reason(good, None, PIPE)
    Z, _ = demos.pairs[0]
    # at first use: nothing is known of the robot when the pipe's model arrives; the hexapod's episode refuses it
    first = _service(ModelVerifier(None, allow_unsigned=True))
    _offer(first, "m-pipe", pipe_bundle.to_bytes())
    assert first.stats()["model_id"] == "m-pipe"
    sent = _start(first, "p-1", Z[0])  # a reset event without a description: the hexapod's (Event v2)
    assert [(type(m).__name__, m.mode) for m in sent] == [("ModeCommand", gait.HELP)]
    assert "the model is for another robot (pipe" in first.stats()["models_refused"]["m-pipe"]
    # at load: the hexapod's reset event names its description; the pipe's model is refused, the good one drives
    loaded = _service(ModelVerifier(None, allow_unsigned=True))
    _offer(loaded, "m-good", good.to_bytes())
    loaded.on_event(messages.Event(robot=ROBOT, episode="p-2", seq=1, stamp=1.0, kind="reset",
                                   detail={"seed": 5, "course": "default"}, robot_spec=HEXAPOD.to_dict()))
    assert _offer(loaded, "m-pipe", pipe_bundle.to_bytes()) == []
    assert loaded.stats()["model_id"] == "m-good" and loaded.counters["models_unfit"] == 1
    assert [type(m).__name__ for m in loaded.on_pose(_pose(0, Z[0], "p-2"))] == ["Belief", "ModeCommand"]
    # a robot whose plant says it is the pipe takes the pipe's model and refuses the hexapod's
    piped = _service(ModelVerifier(None, allow_unsigned=True))
    piped.on_event(messages.Event(robot=ROBOT, episode="q-1", seq=1, stamp=1.0, kind="reset",
                                  detail={"seed": 5, "course": "pipe"}, robot_spec=PIPE.to_dict()))
    assert _offer(piped, "m-good", good.to_bytes()) == [] and "the plant runs pipe" in \
        piped.stats()["models_refused"]["m-good"]
    _offer(piped, "m-pipe", pipe_bundle.to_bytes())
    assert piped.stats()["model_id"] == "m-pipe"

"""Policy adapters (bayes/knn/gmm/bc), the offline trial path and the policy service's decisions, on a small model
bundle fitted to three expert demonstrations of the default course."""

import dataclasses
import json
import logging

import numpy as np
import pytest

from services.courses import load_course
from services.experiment import offline
from services.policy.service import PolicyService, parse_policy_map
from services.security.signing import ModelVerifier
from shared import gait, messages, training
from shared.bundle import Lineage, ModelBundle
from shared.course import Course
from shared.filter import FilterConfig
from shared.guard import GuardConfig
from shared.policy import POLICY_KINDS, BayesConfig, BayesPolicy, TrainedPolicies

#: the policy service's unit tests feed it bundles directly, unsigned (signatures: tests/unit/test_signing.py)
UNSIGNED_OK = ModelVerifier(None, allow_unsigned=True)

FAR_AWAY = (3.9, 2.9, np.pi / 2)  # a corner of the pump hall no demonstration came near


@pytest.fixture(scope="module")
def policies(default_policies):
    return default_policies


def test_bayes_decision_is_a_belief_over_the_model_modes(policies, demos):
    Z, C = demos.pairs[0]
    policy = policies.make("bayes")
    policy.reset(Z[0], gait.HS, seed=1)
    decision = policy.act(Z[0])
    assert decision.mode in policies.bundle.model.modes_.tolist()
    assert set(decision.probabilities) == set(policies.bundle.model.modes_.tolist())
    assert sum(decision.probabilities.values()) == pytest.approx(1.0)
    assert decision.agreement == pytest.approx(max(decision.probabilities.values()))
    assert decision.mode == decision.likeliest
    assert np.allclose(decision.mean, Z[0], atol=0.05)
    assert all(0.0 <= s < 0.1 for s in decision.spread)
    assert policy.particles.shape == (FilterConfig().n_particles, 3)


def test_bayes_same_seed_same_decisions(policies, demos):
    Z, _ = demos.pairs[1]
    runs = []
    for _ in range(2):
        policy = policies.make("bayes")
        policy.reset(Z[0], gait.HS, seed=7)
        runs.append([policy.act(z).mode for z in Z[:15]])
    assert runs[0] == runs[1]


def test_bayes_help_below_the_threshold_is_latched_until_reset(policies, demos):
    Z, _ = demos.pairs[0]
    policy = BayesPolicy(policies.bundle.model, BayesConfig(filter=FilterConfig(help_threshold=1.0)))  # help unless every particle agrees
    policy.reset(Z[0], gait.HS, seed=0)
    decisions = [policy.act(z) for z in Z]
    first_help = next(i for i, d in enumerate(decisions) if d.help)
    assert decisions[first_help].agreement < 1.0
    assert all(d.mode == gait.HELP for d in decisions[first_help:])
    assert all(d.agreement == 1.0 for d in decisions[:first_help])
    policy.reset(Z[0], gait.HS, seed=0)
    assert [policy.act(z).mode for z in Z[:first_help]] == [d.mode for d in decisions[:first_help]]


def test_knn_copies_the_demonstrated_command_and_refuses_unknown_poses(policies, demos):
    Z, C = demos.pairs[2]
    policy = policies.make("knn")
    policy.reset(Z[0], gait.HS)
    decisions = [policy.act(z) for z in Z[:10]]
    assert [d.mode for d in decisions] == C[:10].tolist()  # 1-NN on its own training poses
    assert all(d.agreement == 1.0 and d.spread == (0.0, 0.0, 0.0) for d in decisions)
    assert policy.act(FAR_AWAY).mode == gait.HELP
    assert policy.act(Z[0]).mode == gait.HELP  # latched
    policy.reset(Z[0], gait.HS)
    assert policy.act(Z[0]).mode == C[0]


def test_gmm_probabilities_are_a_posterior(policies, demos):
    Z, _ = demos.pairs[0]
    policy = policies.make("gmm")
    policy.reset(Z[0], gait.HS)
    decision = policy.act(Z[5])
    assert sum(decision.probabilities.values()) == pytest.approx(1.0)
    assert decision.mode == decision.likeliest
    assert decision.mean == pytest.approx(tuple(Z[5]))


def test_bc_remembers_its_last_command_and_never_calls_for_help(policies, demos):
    Z, _ = demos.pairs[0]
    bc, initial = policies.bundle.bc, policies.initial_mode
    policy = policies.make("bc")
    assert policy.kind == "bc"
    policy.reset(Z[0], initial)
    decisions = [policy.act(z) for z in Z[:20]]
    previous = [initial] + [d.mode for d in decisions[:-1]]  # what the robot was commanded one step before
    assert [d.mode for d in decisions] == bc.predict(Z[:20], previous).tolist()
    assert bc.predict(Z[:20], previous).tolist() != bc.predict(Z[:20], initial).tolist()  # memory matters here
    first = decisions[0]
    assert first.probabilities == dict(zip(bc.classes_.tolist(), bc.predict_proba(Z[0], initial)[0].tolist()))
    assert first.agreement == max(first.probabilities.values()) and first.mode == first.likeliest
    assert first.mean == pytest.approx(tuple(Z[0])) and first.spread == (0.0, 0.0, 0.0)
    far = policy.act(FAR_AWAY)
    assert far.mode in bc.classes_.tolist() and policy.act(Z[0]).mode != gait.HELP  # no −1, no latch
    policy.reset(Z[0], initial)  # the memory starts again from the initial mode
    assert policy.act(Z[0]) == first
    with pytest.raises(ValueError, match="initial mode -1 is none the bc policy was fitted to follow"):
        policy.reset(Z[0], gait.HELP)


@pytest.mark.parametrize("kind", ["knn", "gmm", "bc"])
def test_a_step_without_a_measurement_decides_on_the_last_measured_pose(policies, demos, kind):
    """``act(None)`` is the decision a twin makes when it is shown the last measured pose again (for BC: with
    its own last command as the previous mode)."""
    Z, _ = demos.pairs[1]
    policy, twin = policies.make(kind), policies.make(kind)
    for each in (policy, twin):
        each.reset(Z[0], policies.initial_mode)
        for z in Z[:6]:
            each.act(z)
    unmeasured = [policy.act(None) for _ in range(3)]
    assert unmeasured == [twin.act(Z[5]) for _ in range(3)]
    assert all(d.mean == pytest.approx(tuple(Z[5])) for d in unmeasured)
    assert policy.act(Z[6]) == twin.act(Z[6])  # a measurement again: decided on it
    assert policy.act(Z[7], lag=2) == twin.act(Z[7])  # a late one: taken as it is
    with pytest.raises(ValueError, match="lag must be a non-negative number of steps"):
        policy.act(Z[8], lag=-1)


def test_config_and_factory_validation(policies):
    with pytest.raises(ValueError, match="n_particles"):
        BayesConfig.from_dict({"filter": {"n_particles": 0}})
    with pytest.raises(ValueError, match="measurement_std"):
        BayesConfig(measurement_std=(0.01, 0.0, 0.02))
    with pytest.raises(ValueError, match="propagation"):
        BayesConfig.from_dict({"filter": {"propagation": "magic"}})
    with pytest.raises(ValueError, match="candidate_modes"):
        BayesConfig.from_dict({"filter": {"candidate_modes": "random"}})
    with pytest.raises(ValueError, match="unknown BayesConfig"):
        BayesConfig.from_dict({"particles": 3})
    with pytest.raises(ValueError, match="unknown FilterConfig"):
        BayesConfig.from_dict({"filter": {"particles": 3}})
    with pytest.raises(ValueError, match="unknown guard"):
        BayesConfig.from_dict({"guard": {"sigma": 3}})
    assert BayesConfig.from_dict({"filter": {"n_particles": 50}}).filter.n_particles == 50
    assert BayesConfig.from_dict({"guard": None}).guard is None
    assert BayesConfig.from_dict(json.loads(json.dumps(BayesConfig().to_dict()))) == BayesConfig()  # as services pass it
    with pytest.raises(ValueError, match="measurement_std has 2 values; the model.s state has 3"):
        BayesPolicy(policies.bundle.model, BayesConfig(measurement_std=(0.01, 0.01))).reset((0.4, 0.5, 0.0), gait.HS)
    with pytest.raises(ValueError, match="unknown policy"):
        policies.make("svm")
    with pytest.raises(ValueError, match="reset"):
        BayesPolicy(policies.bundle.model).act((0.4, 0.5, 0.0))
    assert policies.initial_mode == gait.HS


@pytest.mark.parametrize("make, setting, value", [
    (BayesConfig, "coverage_scale_guarded", 0.5), (BayesConfig, "coverage_scale_guarded", None),
    (GuardConfig, "sigmas", -1.0), (GuardConfig, "sigmas", True), (GuardConfig, "fallback", 1.5),
    (GuardConfig, "fallback", "any"), (GuardConfig, "unheld", 1), (GuardConfig, "lookahead", None)])
def test_fail_safe_settings_out_of_range_are_refused(make, setting, value):
    with pytest.raises(ValueError, match=f"{setting} must be"):
        make(**{setting: value})
    assert BayesConfig(guard=None).guard is None and GuardConfig(fallback=None).fallback is None  # None: off


def test_trained_policies_come_from_the_bundle_alone(policies, demos):
    """Every kind is ready from the bundle's bytes: the same decisions as the in-process bundle, no demos."""
    travelled = TrainedPolicies(ModelBundle.from_bytes(policies.bundle.to_bytes()))
    Z, _ = demos.pairs[1]
    for kind in POLICY_KINDS:
        runs = []
        for source in (policies, travelled):
            policy = source.make(kind)
            policy.reset(Z[0], gait.HS, seed=3)
            runs.append([policy.act(z).mode for z in Z[:20]])
        assert runs[0] == runs[1], kind
    paper = offline.train(demos.pairs, preset="paper")
    assert paper.bundle.params == training.preset_params("paper") and paper.initial_mode == gait.HS  # no mode known
    assert policies.bundle.params == training.resolve_params()


# ---------------------------------------------------------------------------------------------- offline trials


def test_summarise_counts_and_distances():
    row = offline.summarise(["goal", "collision", "goal", "help", "timeout"], [5.0, 1.0, 6.0, 0.0, 2.0])
    assert row == {"success": 2, "collision": 1, "help": 1, "timeout": 1, "distance_success": 5.5,
                   "distance_failure": 1.0}
    assert offline.summarise(["goal"], [4.0])["distance_failure"] is None
    with pytest.raises(ValueError):
        offline.summarise(["crashed"], [1.0])


def test_trial_starts_are_in_the_region_reproducible_and_avoid_the_demo_starts(course, demos):
    starts = offline.trial_starts(course, 8, seed=3, avoid=demos.starts)
    assert starts == offline.trial_starts(course, 8, seed=3, avoid=demos.starts)
    assert all(course.start.contains(s) for s in starts)
    assert not set(starts) & set(demos.starts)
    # a start equal to a demonstration's is drawn again
    assert offline.trial_starts(course, 1, seed=3, avoid=[starts[0]])[0] != starts[0]


def test_run_trials_records_a_consistent_run(course, policies):
    starts = offline.trial_starts(course, 2, seed=0)
    trials = offline.run_trials(lambda: policies.make("knn"), course, starts, seed=0)
    assert [t.start for t in trials] == starts
    for trial in trials:
        assert trial.outcome in ("goal", "collision", "help", "timeout")
        assert trial.steps == len(trial.modes) == len(trial.decisions) == len(trial.poses) - 1
        assert np.allclose(trial.true_poses[0], trial.start)
        assert trial.distance == pytest.approx(
            np.sum(np.linalg.norm(np.diff(trial.true_poses[:, :2], axis=0), axis=1)), rel=1e-9)
    again = offline.run_trials(lambda: policies.make("knn"), course, starts, seed=0)
    assert [t.modes for t in again] == [t.modes for t in trials]


# ---------------------------------------------------------------------------------------------- policy service


def _announced(model_id: str, blob: bytes) -> bytes:
    return messages.encode(messages.ModelAnnouncement(model_id=model_id, created=1.0, schema="test", size=len(blob)))


def _service(default="bayes", policy_map=None):
    return PolicyService(default, policy_map or {}, BayesConfig(), logging.getLogger("test.policy"),
                         verifier=UNSIGNED_OK)


def _pose(robot, seq, z, episode="p-1", height="high"):
    return messages.Pose(robot=robot, episode=episode, seq=seq, stamp=1.0 + seq, x=float(z[0]), y=float(z[1]),
                         theta=float(z[2]), measured_seq=seq, height=height, mode=gait.HS,
                         source="" if seq == 0 else "policy")


def _reset(robot, episode="p-1", seed=5):
    return messages.Event(robot=robot, episode=episode, seq=1, stamp=1.0, kind="reset",
                          detail={"seed": seed, "course": "default"})


def _end(robot, kind, pose_seq, episode="p-1"):
    """The plant's outcome event at its final pose ``pose_seq``."""
    return messages.Event(robot=robot, episode=episode, seq=2, stamp=1.0, kind=kind, detail={"pose_seq": pose_seq})


def test_service_decides_once_per_new_measurement(policies, demos):
    service = _service()
    blob = policies.bundle.to_bytes()
    assert service.on_model("mimic/models/m1", blob, _announced("m1", blob)) == []
    Z, _ = demos.pairs[0]
    assert service.on_pose(_pose("hex9", 0, Z[0])) == []  # the first pose overtook the reset event
    belief, command = service.on_event(_reset("hex9"))
    assert isinstance(belief, messages.Belief) and isinstance(command, messages.ModeCommand)
    assert command.source == "policy" and command.robot == "hex9" and belief.seq == command.seq
    assert command.episode == belief.episode == "p-1" and command.pose_seq == belief.pose_seq == 0
    messages.encode(belief), messages.encode(command)  # valid on the wire
    assert service.on_pose(_pose("hex9", 0, Z[0])) == []  # the fixed-rate re-publication of the same seq
    _, second = service.on_pose(_pose("hex9", 1, Z[1]))
    assert second.pose_seq == 1
    # the same episode replayed in-process gives the same commands (filter seeded by the episode's seed)
    replay = BayesPolicy(policies.bundle.model, BayesConfig())
    replay.reset(Z[0], gait.HS, seed=5)
    assert [replay.act(Z[0]).mode, replay.act(Z[1]).mode] == [command.mode, second.mode]
    service.on_event(_end("hex9", "goal", 2))
    assert service.on_pose(_pose("hex9", 2, Z[2])) == []
    assert service.on_pose(_pose("hex9", 0, Z[2], episode="stale-9")) == []  # an episode never announced
    assert service.stats()["counters"]["decisions"] == 2


def _driving_hex9(policies, demos) -> tuple[PolicyService, np.ndarray]:
    """A service with model m1 that has answered the first pose of hex9's episode p-1; the episode's poses."""
    service = _service()
    blob = policies.bundle.to_bytes()
    service.on_model("mimic/models/m1", blob, _announced("m1", blob))
    Z, _ = demos.pairs[0]
    service.on_event(_reset("hex9"))
    service.on_pose(_pose("hex9", 0, Z[0]))
    return service, Z


def test_service_sends_a_lost_command_again_without_deciding_again(policies, demos):
    service, Z = _driving_hex9(policies, demos)
    _, command = service.on_pose(_pose("hex9", 1, Z[1]))
    watchdog = messages.Event(robot="hex9", episode="p-1", seq=3, stamp=2.0, kind="watchdog",
                              detail={"pose_seq": 1, "idle_seconds": 1.0})
    assert service.on_event(watchdog) == [command]  # the very command, its seq too: one decision
    assert service.on_event(watchdog) == [command]
    assert service.counters["decisions"] == 2 and service.counters["commands_sent_again"] == 2
    waiting_elsewhere = messages.Event(robot="hex9", episode="p-1", seq=4, stamp=2.0, kind="watchdog",
                                       detail={"pose_seq": 2, "idle_seconds": 1.0})
    assert service.on_event(waiting_elsewhere) == []


def test_service_refuses_bad_models_and_keeps_the_current_one(policies):
    service = _service()
    blob = policies.bundle.to_bytes()
    service.on_model("mimic/models/m1", blob, _announced("m1", blob))
    garbage = b"\x93not a model"
    model_only = policies.bundle.model.to_bytes()  # a bare model, no baselines: not a bundle
    for payload, attachment in [(garbage, _announced("m2", garbage)), (blob, None), (blob, b"\xc1"),
                                (blob[:-5], _announced("m3", blob)), (model_only, _announced("m4", model_only))]:
        service.on_model("mimic/models/bad", payload, attachment)
    stats = service.stats()
    assert stats["model_id"] == "m1"
    assert stats["counters"]["models_rejected"] == 5 and stats["rejected_total"] == 5


def test_service_hot_swap_keeps_the_episode_model_until_reset(policies, demos):
    service, Z = _driving_hex9(policies, demos)
    other = dataclasses.replace(policies.bundle, lineage=Lineage(("a", "b", "c")))  # another model, m2
    blob2 = other.to_bytes()
    assert blob2 != policies.bundle.to_bytes()
    service.on_model("mimic/models/m2", blob2, _announced("m2", blob2))
    assert service.stats()["model_id"] == "m2"
    assert len(service.on_pose(_pose("hex9", 1, Z[1]))) == 2  # no step dropped across the swap
    assert service.stats()["robots"]["hex9"]["model_id"] == "m1"
    service.on_event(_reset("hex9", "p-2"))
    service.on_pose(_pose("hex9", 0, Z[0], "p-2"))
    assert service.stats()["robots"]["hex9"]["model_id"] == "m2"


def test_service_help_stops_commanding_until_reset(policies, demos):
    service = _service(default="knn")
    blob = policies.bundle.to_bytes()
    service.on_model("mimic/models/m1", blob, _announced("m1", blob))
    service.on_event(_reset("hex9"))
    _, command = service.on_pose(_pose("hex9", 0, FAR_AWAY))
    assert command.mode == gait.HELP
    service.on_event(_end("hex9", "help", 1))
    assert service.on_pose(_pose("hex9", 1, FAR_AWAY)) == []
    service.on_event(_reset("hex9", "p-2"))
    _, command = service.on_pose(_pose("hex9", 0, demos.pairs[0][0][0], "p-2"))
    assert command.mode != gait.HELP


def test_service_waits_for_a_model_then_starts_at_the_current_pose(policies, demos):
    service = _service(default="off", policy_map={"hex9": "bayes"})
    Z, _ = demos.pairs[0]
    service.on_event(_reset("hex9"))
    assert service.on_pose(_pose("hex9", 0, Z[0])) == []
    assert service.on_pose(_pose("hex1", 0, Z[0])) == [] and "hex1" not in service.robots  # not ours
    blob = policies.bundle.to_bytes()
    out = service.on_model("mimic/models/m1", blob, _announced("m1", blob))
    assert [type(m).__name__ for m in out] == ["Belief", "ModeCommand"]


def test_policy_map_parsing():
    assert parse_policy_map(" hex1=bayes, hex2=knn ,") == {"hex1": "bayes", "hex2": "knn"}
    for bad in ("hex1", "hex1=svm", "hex*=bayes"):
        with pytest.raises(ValueError):
            parse_policy_map(bad)


class _Bytes(bytes):
    def to_bytes(self) -> bytes:
        return bytes(self)


class _Sample:
    """What ``handle_batch`` reads of a zenoh.Sample."""

    def __init__(self, key: str, message=None, payload: bytes | None = None, attachment: bytes | None = None):
        self.key_expr = key
        self.payload = _Bytes(messages.encode(message) if payload is None else payload)
        self.attachment = None if attachment is None else _Bytes(attachment)


def test_batch_gives_no_command_for_a_pose_whose_outcome_came_with_it(policies, demos):
    from services.policy.service import handle_batch
    from shared import keys

    service = _service()
    blob = policies.bundle.to_bytes()
    Z, _ = demos.pairs[0]
    out = handle_batch(service, [
        _Sample(keys.model_key("m1"), payload=blob, attachment=_announced("m1", blob)),
        _Sample(keys.pose_key("hex9"), _pose("hex9", 0, Z[0])),      # overtook its reset event
        _Sample(keys.events_key("hex9"), _reset("hex9")),
        _Sample(keys.pose_key("hex9"), _pose("hex9", 0, Z[0])),      # fixed-rate re-publication
        _Sample(keys.cmd_key("hex9"), payload=b"ignored: not for the policy"),
    ])
    assert [type(m).__name__ for m in out] == ["Belief", "ModeCommand"]
    out = handle_batch(service, [
        _Sample(keys.pose_key("hex9"), _pose("hex9", 1, Z[1])),
        _Sample(keys.events_key("hex9"), _end("hex9", "collision", 1)),
    ])
    assert out == [] and service.stats()["counters"]["decisions"] == 1
    assert handle_batch(service, [_Sample("mimic/hex*/mocap/pose", payload=b"x"),
                                  _Sample(keys.pose_key("hex9"), payload=b"\xc1")]) == []
    assert service.stats()["rejected_total"] == 2


def test_the_bayesian_policy_calls_for_help_when_it_leaves_the_demonstrations(policies, demos):
    Z, _ = demos.pairs[0]
    coverage = policies.bundle.coverage
    assert coverage is not None and coverage.threshold_ > 0
    # follow the first demonstration for 10 steps, then slide sideways away from every demonstrated pose
    path = [Z[t] for t in range(10)] + [Z[9] + [0.0, 0.05 * k, 0.0] for k in range(1, 30)]
    outcomes = {}
    for switch in (True, False):
        config = BayesConfig(coverage_help=switch)
        policy = BayesPolicy(policies.bundle.model, config, coverage)
        policy.reset(path[0], gait.HS, seed=1)
        decisions = []
        for pose in path:
            decisions.append(policy.act(pose))
            if decisions[-1].help:
                break
        outcomes[switch] = decisions
    helped = outcomes[True][-1]
    assert helped.help and helped.help_reason == "coverage"
    at = len(outcomes[True]) - 1
    assert at >= 10 and coverage.distance(path[at])[0] > coverage.threshold_
    assert not any(d.help_reason == "coverage" for d in outcomes[False])
    assert [d.mode for d in outcomes[False][:at]] == [d.mode for d in outcomes[True][:at]]  # nothing else changes
    # with the step guard on (a map, here with its walls far away) the coverage rule applies 1.5 times as far out
    layout = {**load_course("default").to_dict(), "overhead": [], "low": [],
              "walls": [{"points": [[-10.0, -10.0], [20.0, -10.0], [20.0, 20.0], [-10.0, 20.0], [-10.0, -10.0]],
                         "thickness": 0.05}]}
    guarded = BayesPolicy(policies.bundle.model, BayesConfig(), coverage)
    guarded.reset(path[0], gait.HS, seed=1, course=Course.from_dict(layout))
    decisions = [guarded.act(pose) for pose in path]
    later = next(k for k, d in enumerate(decisions) if d.help)
    assert decisions[later].help_reason == "coverage" and later > at
    assert coverage.distance(path[later])[0] > 1.5 * coverage.threshold_


def test_service_state_stays_bounded_under_poses_for_ever_new_robots():
    service = PolicyService("bayes", {"hexmapped": "knn"}, BayesConfig(), logging.getLogger("test.policy"),
                            verifier=UNSIGNED_OK, max_robots=8)
    for i in range(1000):
        service.on_pose(_pose(f"hexflood{i}", 3, (0.4, 0.5, 0.0)))
    assert len(service.robots) == 8 and service.counters["robots_over_limit"] == 992
    service.on_pose(_pose("hexmapped", 3, (0.4, 0.5, 0.0)))  # a robot of the map is always followed
    assert "hexmapped" in service.robots


def test_service_joins_only_the_episode_it_asked_its_plant_about(policies, demos):
    service = _service()
    service.on_model("mimic/models/m-1", policies.bundle.to_bytes(), _announced("m-1", policies.bundle.to_bytes()))
    z = demos.pairs[0][0][5]
    assert service.on_pose(_pose("hex1", 5, z, episode="p-9")) == [] and service.lookups == ["hex1"]
    with pytest.raises(ValueError, match="not the reset of an episode asked about"):
        service.join(_reset("hex1", episode="p-8"))  # a forged or stale answer
    belief, command = service.join(_reset("hex1", episode="p-9"))
    assert (command.episode, command.pose_seq, command.source) == ("p-9", 5, "policy")
    assert service.counters["joined_mid_episode"] == 1


def test_service_does_not_ask_its_plant_about_a_late_pose_of_an_episode_that_has_ended(policies, demos):
    service = _service()
    service.on_model("mimic/models/m-1", policies.bundle.to_bytes(), _announced("m-1", policies.bundle.to_bytes()))
    z = demos.pairs[0][0][5]
    service.on_event(_reset("hex1", episode="p-1"))
    service.on_event(_reset("hex1", episode="p-2"))
    assert service.on_pose(_pose("hex1", 5, z, episode="p-1")) == [] and service.lookups == []
    assert service.on_pose(_pose("hex1", 5, z, episode="p-3")) == [] and service.lookups == ["hex1"]


def _crate_past_the_step(course, pose, mode):
    """``course`` with a crate dropped 1 cm past the front of the slip-free step of ``mode`` from ``pose``."""
    x, y, theta = gait.nominal_pose(pose, mode)
    front = np.array([x, y]) + (course.gait.robot_length / 2 + 0.01) * np.array([np.cos(theta), np.sin(theta)])
    layout = course.to_dict()
    layout["low"].append({"polygon": (front + [[0, -0.05], [0.1, -0.05], [0.1, 0.05], [0, 0.05]]).tolist()})
    return Course.from_dict(layout)


def test_the_bayesian_policy_refuses_a_step_into_an_obstacle_of_the_episodes_course(course, policies, demos):
    Z, _ = demos.pairs[0]

    def run(on, fallback=None):
        policy = TrainedPolicies(policies.bundle, BayesConfig(guard=GuardConfig(fallback=fallback))).make("bayes")
        decisions = []
        policy.reset(Z[0], gait.HS, seed=1, course=on)
        for pose in Z[:20]:
            decisions.append(policy.act(pose))
            if decisions[-1].help:
                break
        return decisions

    unguarded = run(None)
    crated = _crate_past_the_step(course, Z[10], unguarded[10].mode)  # where the robot's 11th step would end
    blocked, clear = run(crated), run(course)
    assert len(blocked) == 11 and blocked[-1].help and blocked[-1].help_reason == "clearance"
    assert blocked[-1].likeliest == unguarded[10].mode  # the step it refused
    assert [d.mode for d in blocked[:10]] == [d.mode for d in unguarded[:10]]
    assert not any(d.help for d in clear + unguarded)
    assert [d.mode for d in clear] == [d.mode for d in unguarded]
    turned = run(crated, fallback=0.0)  # as shipped: a mode the particles hold that clears it
    assert not turned[10].help and turned[10].mode != unguarded[10].mode
    assert [d.mode for d in turned[:10]] == [d.mode for d in unguarded[:10]]


def _at_the_11th_pose(policies, demos, blocked, **settings):
    """A Bayesian policy (``settings`` of its ``GuardConfig``) on ``blocked`` after the first 10 poses of the first
    demonstration, and the 11th pose."""
    Z, _ = demos.pairs[0]
    policy = TrainedPolicies(policies.bundle, BayesConfig(guard=GuardConfig(**settings))).make("bayes")
    policy.reset(Z[0], gait.HS, seed=1, course=blocked)
    for pose in Z[:10]:
        assert not policy.act(pose).help
    return policy, np.asarray(Z[10], dtype=float)


def test_a_refused_step_falls_back_to_the_likeliest_safe_mode_enough_particles_hold(course, policies, demos):
    Z, C = demos.pairs[0]
    assert C[9] == gait.LS  # the 11th pose is under the rack, in the low gait
    blocked = _crate_past_the_step(course, Z[10], gait.LS)  # a turn in place from the 11th pose still clears it
    policy, where = _at_the_11th_pose(policies, demos, blocked, fallback=0.25, unheld=False)
    assert policy.height_ == "low"
    assert not policy.guard_.is_safe(where, gait.LS, "low") and policy.guard_.is_safe(where, gait.LF, "low")
    assert policy._safe_mode(where, gait.LS, {gait.LS: 0.6, gait.LF: 0.2, gait.LR: 0.2}) == gait.HELP  # too few
    assert policy._safe_mode(where, gait.LS, {gait.LS: 0.5, gait.LF: 0.3, gait.LR: 0.2}) == gait.LF
    strict, _ = _at_the_11th_pose(policies, demos, blocked, fallback=None)  # unheld does not apply
    assert strict._safe_mode(where, gait.LS, {gait.LS: 0.5, gait.LF: 0.3, gait.LR: 0.2}) == gait.HELP


def test_with_no_held_mode_safe_the_guard_takes_the_nearest_mode_it_passes(course, policies, demos):
    Z, _ = demos.pairs[0]
    blocked = _crate_past_the_step(course, Z[10], gait.LS)
    policy, where = _at_the_11th_pose(policies, demos, blocked, unheld=True)
    passes = [mode for mode in gait.WALK_MODES if policy.guard_.is_safe(where, mode, "low")]
    assert gait.nearest_modes(gait.LS)[:2] == [gait.LF, gait.LR] and {gait.LF, gait.LR} <= set(passes)
    assert gait.LS not in passes
    assert policy._safe_mode(where, gait.LS, {gait.LS: 1.0}) == gait.LF  # the nearest, though no particle holds it
    assert policy._safe_mode(where, gait.LS, {gait.LS: 0.6, gait.LR: 0.4}) == gait.LR  # a held mode first
    unheld_off, _ = _at_the_11th_pose(policies, demos, blocked, unheld=False)
    assert unheld_off._safe_mode(where, gait.LS, {gait.LS: 1.0}) == gait.HELP


def test_with_lookahead_the_guard_prefers_a_mode_that_leaves_a_step_open(course, policies, demos):
    policy, _ = _at_the_11th_pose(policies, demos, course)  # in the low gait, under the rack
    guard, params = policy.guard_, course.gait
    # facing the wall that ends the first corridor (x = 2.6, 5 cm thick): a straight step ends 2 cm outside the
    # margin, and from there every step closes in on the wall
    cornered = np.array([2.6 - 0.025 - params.robot_length / 2 - params.nominal_step(gait.LS)[0] - guard.margin_
                         - 0.02, 0.475, 0.0])
    assert guard.is_safe(cornered, gait.LS, "low") and not guard.is_safe(cornered, gait.LS, "low", lookahead=True)
    assert guard.is_safe(cornered, gait.LR, "low", lookahead=True)
    assert policy._safe_mode(cornered, gait.LS, {gait.LS: 0.7, gait.LR: 0.3}) == gait.LR  # the turn, though less likely
    assert policy._safe_mode(cornered, gait.LS, {gait.LS: 1.0}) == gait.LF  # a turn no particle holds leaves room
    held_only, _ = _at_the_11th_pose(policies, demos, course, unheld=False)
    assert held_only._safe_mode(cornered, gait.LS, {gait.LS: 1.0}) == gait.LS  # nothing held leaves room: it steps
    one_step, _ = _at_the_11th_pose(policies, demos, course, lookahead=False)
    assert one_step._safe_mode(cornered, gait.LS, {gait.LS: 0.7, gait.LR: 0.3}) == gait.LS


def test_without_a_measurement_the_guard_checks_from_the_pose_dead_reckoned_from_the_last_one(course, policies,
                                                                                               demos):
    policy, z = _at_the_11th_pose(policies, demos, course)
    params = course.gait
    first = policy.act(z)
    assert (policy.unmeasured_, policy.reckoned_.tolist()) == (0, list(z))
    second = policy.act(None)  # occluded: the step just executed from z, the next from where it ends
    reckoned = gait.nominal_pose(z, first.mode, params)
    assert policy.unmeasured_ == 1 and np.allclose(policy.reckoned_, reckoned)
    policy.act(None)
    assert policy.unmeasured_ == 2 and np.allclose(policy.reckoned_, gait.nominal_pose(reckoned, second.mode, params))
    late = np.asarray(demos.pairs[0][0][11], dtype=float)  # a measurement of the pose two steps back comes in late
    executed = list(policy.executed_)[-2:]
    policy.act(late, lag=2)
    assert policy.unmeasured_ == 2
    assert np.allclose(policy.reckoned_, gait.nominal_pose(gait.nominal_pose(late, executed[0], params), executed[1],
                                                           params))
    policy.act(np.asarray(demos.pairs[0][0][12], dtype=float))
    assert policy.unmeasured_ == 0


def _course_map_service(answers):
    """A service whose plant answers ``plant/course`` queries with ``answers`` in turn; the robots it asked for."""
    service, asked = _service(), []

    def fetch(robot):
        asked.append(robot)
        return answers.pop(0)

    service.fetch_course = fetch
    return service, asked


def test_service_asks_the_plant_for_the_course_map_once_and_guards_with_it(course, policies, demos):
    service, asked = _course_map_service([messages.CourseMap(robot="hex9", course="default", layout=course.to_dict())])
    blob = policies.bundle.to_bytes()
    service.on_model("mimic/models/m1", blob, _announced("m1", blob))
    Z, _ = demos.pairs[0]
    for episode in ("p-1", "p-2"):
        service.on_event(_reset("hex9", episode=episode))
        service.on_pose(_pose("hex9", 0, Z[0], episode=episode))
        assert service.robots["hex9"].episode.policy.guard_.course is service.robots["hex9"].maps["default"]
    assert asked == ["hex9"] and service.counters["course_maps_loaded"] == 1
    knn = _service("knn")
    knn.fetch_course = lambda robot: pytest.fail("a baseline has no step guard: it needs no map")
    knn.on_event(_reset("hex9"))


def test_service_counts_the_steps_the_guard_turned_aside(course, policies, demos):
    Z, _ = demos.pairs[0]
    crated = _crate_past_the_step(course, Z[10], gait.LS)
    service, _ = _course_map_service([messages.CourseMap(robot="hex9", course="default", layout=crated.to_dict())])
    blob = policies.bundle.to_bytes()
    service.on_model("mimic/models/m1", blob, _announced("m1", blob))
    service.on_event(_reset("hex9", seed=1))
    sent = [service.on_pose(_pose("hex9", seq, Z[seq])) for seq in range(11)]
    belief, command = sent[-1]
    assert command.mode != gait.HELP and command.mode != belief.likeliest_mode == gait.LS
    assert service.counters["steps_turned_aside"] == 1
    filter_ = service.robots["hex9"].episode.policy.filter_
    assert np.all(filter_.modes_[filter_.mode_columns_] == command.mode)  # the particles moved under what runs


@pytest.mark.parametrize("answer", [None, "other course", "bad layout"])
def test_service_without_a_map_of_the_episodes_course_runs_it_unguarded_and_counts_it(course, policies, demos,
                                                                                       answer):
    layout = course.to_dict()
    if answer == "bad layout":
        layout["walls"] = "none"
    reply = None if answer is None else messages.CourseMap(robot="hex9",
                                                           course="long" if answer == "other course" else "default",
                                                           layout=layout)
    service, _ = _course_map_service([reply])
    blob = policies.bundle.to_bytes()
    service.on_model("mimic/models/m1", blob, _announced("m1", blob))
    Z, _ = demos.pairs[0]
    service.on_event(_reset("hex9"))
    assert service.on_pose(_pose("hex9", 0, Z[0])) != []  # it drives all the same
    assert service.robots["hex9"].episode.policy.guard_ is None
    assert service.counters["course_maps_missing"] == 1 and service.rejects.total == 1


@pytest.mark.parametrize("noise", [True, False])
def test_noisy_readings_widen_the_filters_measurement_model_not_the_guards_margin(course, policies, demos, noise):
    """Readings 5× noisier than the plant's usual (x, y 1 cm, θ 0.05 rad) on the first demonstration's path: the
    filter's measurement model widens to the heading noise it finds; with ``GuardConfig(noise=False)`` it keeps its
    configured stds and the guard takes all the noise for slip."""
    Z, _ = demos.pairs[0]
    rng = np.random.default_rng(2)
    noisy = np.asarray(Z, dtype=float) + rng.normal(0.0, [0.01, 0.01, 0.05], (len(Z), 3))
    policy = TrainedPolicies(policies.bundle, BayesConfig(guard=GuardConfig(noise=noise))).make("bayes")
    policy.reset(noisy[0], gait.HS, seed=1, course=course)
    for pose in noisy:
        if policy.act(pose).help:
            break
    configured = np.asarray(BayesConfig().measurement_std)
    model_std = np.asarray(policy.filter_.measurement_model.std)
    if noise:
        assert model_std[2] > 1.2 * configured[2] and np.all(model_std >= configured)
        assert policy.guard_.noise_variance_[2] > 0.0
    else:
        assert np.array_equal(model_std, configured) and np.all(policy.guard_.noise_variance_ == 0.0)


def test_without_a_map_the_bayesian_policy_calls_for_help_past_the_longest_demonstration(policies, demos):
    """The duration rule (shared/coverage.py): on a robot without a map an episode that has run as long as the
    longest demonstration and not ended calls for help; with a map (the hexapod's course) the rule is off."""
    Z, _ = demos.pairs[0]
    coverage = policies.bundle.coverage
    limit = coverage.longest_
    assert limit == max(len(Zi) for Zi, _ in demos.pairs)
    path = [Z[min(t, len(Z) - 1)] for t in range(limit + 5)]
    decided = {}
    for name, course, config in [("mapless", None, BayesConfig(coverage_help=False, guard=None)),
                                 ("off", None, BayesConfig(coverage_help=False, guard=None, duration_help=False)),
                                 ("mapped", load_course("default"), BayesConfig(coverage_help=False))]:
        policy = BayesPolicy(policies.bundle.model, config, coverage)
        policy.reset(path[0], gait.HS, seed=1, course=course)
        decided[name] = [policy.act(pose) for pose in path]
    reasons = [d.help_reason for d in decided["mapless"]]
    assert reasons.index("duration") == limit and not any(d.help for d in decided["mapless"][:limit])
    assert "duration" not in [d.help_reason for d in decided["off"] + decided["mapped"]]
    assert [d.mode for d in decided["off"][:limit]] == [d.mode for d in decided["mapless"][:limit]]
    with pytest.raises(ValueError, match="duration_help"):
        BayesConfig(duration_help=1)

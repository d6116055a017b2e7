"""The secured bus with real processes: authentication, per-role access control, signed models, TLS and mutual
TLS, the locked-down trainer, and hostile payloads from authorised clients."""

from __future__ import annotations

import contextlib
import os
import random
import subprocess
import sys
import time

import httpx
import msgpack
import pytest
import zenoh

from services.clients.bus import reset, run_episode, serve_bundle
from services.courses import load_course
from services.experiment import offline
from services.launcher import Supervisor, alive_services
from services.security.local import LocalSecrets
from services.security.roles import ROLES
from services.security.signing import ModelSigner, generate_key_pair
from services.zenoh_util import client_config, query_json
from shared import gait, keys, messages

from .conftest import ROBOT, free_port, wait_for

#: the robot the policy drives (ROBOT's plant has no driver: only the test commands it)
IMITATOR = "hex2"


@pytest.fixture(scope="module")
def bundle() -> bytes:
    demos = offline.expert_demonstrations(load_course("default"), n=3, seed=0)
    return offline.train(demos.pairs).bundle.to_bytes()


@pytest.fixture
def secured(tmp_path):
    """Router, ROBOT's plant and logger, IMITATOR's plant and a policy driving it, on a bus with credentials
    and the access-control policy; the secrets are in ``group.secrets``."""
    secrets = LocalSecrets.create(tmp_path / "secrets")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    env = {"MIMIC_POLICY": "off", "MIMIC_POLICY_MAP": f"{IMITATOR}=bayes"}
    with contextlib.ExitStack() as stack:
        group = stack.enter_context(Supervisor(endpoint, ROBOT, tmp_path, extra_env=env, secrets=secrets,
                                               echo=False))
        group.start(["router"])
        group.wait_alive(30)
        group.start(["plant", "logger", "policy"])
        imitator = stack.enter_context(Supervisor(endpoint, IMITATOR, tmp_path, secrets=secrets, echo=False))
        imitator.start(["plant"])
        group.wait_alive(60)
        imitator.wait_alive(60)
        yield group


@contextlib.contextmanager
def session_as(group: Supervisor, role: str, robot: str = ROBOT):
    """A session logged in as ``role`` (the plant's and teleop's: ``robot``'s login)."""
    auth = group.secrets.auth(role, robot)
    with zenoh.open(client_config([group.endpoint], wait_seconds=10.0, auth=auth)) as session:
        time.sleep(0.3)  # its declarations reach the router
        yield session


def _stats(session, robot: str, service: str) -> dict:
    replies = query_json(session, keys.stats_key(robot, service))
    assert len(replies) == 1, f"{service} of {robot}: {replies}"
    return replies[0]


def _announce(model_id: str, blob: bytes) -> bytes:
    return messages.encode(messages.ModelAnnouncement(model_id=model_id, created=1.0, schema="test", size=len(blob)))


@pytest.mark.slow
def test_no_session_without_the_right_credentials(secured):
    with pytest.raises(zenoh.ZError):
        zenoh.open(client_config([secured.endpoint], wait_seconds=2.0))
    wrong = secured.secrets.auth("view")
    with pytest.raises(zenoh.ZError):
        zenoh.open(client_config([secured.endpoint], wait_seconds=2.0,
                                 auth=type(wrong)(user="view", password=wrong.password + "x")))
    with session_as(secured, "view") as view:
        assert {"plant", "logger", "router"} <= alive_services(view, ROBOT)


@pytest.mark.slow
def test_only_the_teleop_and_the_policy_roles_move_a_robot(secured):
    with session_as(secured, "experiment") as experiment:
        reply = run_reset(experiment)
        command = messages.ModeCommand(robot=ROBOT, episode=reply.pose.episode, pose_seq=0, seq=1, stamp=time.time(),
                                       mode=gait.HS, source="policy")
        for role, robot in (("experiment", ROBOT), ("view", ROBOT), ("logger", ROBOT), ("trainer", ROBOT),
                            ("plant", ROBOT), ("teleop", IMITATOR)):  # another robot's teleop included
            with session_as(secured, role, robot) as forger:
                for _ in range(5):
                    forger.put(keys.cmd_key(ROBOT), messages.encode(command))
        time.sleep(1.0)
        plant = _stats(experiment, ROBOT, "plant")
        assert plant["counters"].get("commands", 0) == 0 and plant["pose_seq"] == 0, plant
        with session_as(secured, "teleop") as teleop:  # the control: the same command from a role allowed to
            teleop.put(keys.cmd_key(ROBOT), messages.encode(command))
            wait_for(lambda: _stats(experiment, ROBOT, "plant")["pose_seq"] == 1, 5, "the teleop's command")


def run_reset(session) -> messages.ResetReply:
    return reset(session, ROBOT, "default", seed=3)


@pytest.mark.slow
def test_wrong_roles_cannot_publish_events_answer_queryables_or_read_models(secured, bundle):
    signed = secured.secrets.signer().sign("m-good", bundle, sequence=1)
    with session_as(secured, "experiment") as experiment, session_as(secured, "teleop") as teleop, \
            session_as(secured, "plant") as plant_role:
        # a forged goal event mid-episode never reaches the logger
        reply = run_reset(experiment)
        recording = wait_for(lambda: (s := _stats(experiment, ROBOT, "logger"))["recording"] and s, 10,
                             "the logger to record the episode")
        goal = messages.Event(robot=ROBOT, episode=reply.pose.episode, seq=99, stamp=time.time(), kind="goal",
                              detail={"steps": 10})
        teleop.put(keys.events_key(ROBOT), messages.encode(goal))
        experiment.put(keys.events_key(ROBOT), messages.encode(goal))
        time.sleep(1.0)
        logger = _stats(experiment, ROBOT, "logger")  # still recording the same episode: no goal reached it
        assert logger["recording"] == recording["recording"] and logger["finished"] == recording["finished"], logger
        # a fake plant/reset queryable and a fake mimic/models/latest answer nothing
        fakes = [teleop.declare_queryable(keys.reset_key(ROBOT), lambda q: q.reply(keys.reset_key(ROBOT), b"fake")),
                 experiment.declare_queryable(keys.LATEST_MODEL_KEY,
                                              lambda q: q.reply(keys.LATEST_MODEL_KEY, signed,
                                                                attachment=_announce("m-good", signed)))]
        time.sleep(0.5)
        replies = list(experiment.get(keys.reset_key(ROBOT), payload=messages.encode(
            messages.ResetRequest(course="default", seed=4)), timeout=3.0))
        assert [r.ok.payload.to_bytes() != b"fake" for r in replies if r.ok] == [True], replies
        with session_as(secured, "policy") as policy_role:
            assert [r for r in policy_role.get(keys.LATEST_MODEL_KEY, timeout=2.0) if r.ok] == []
        for fake in fakes:
            fake.undeclare()
        # the plant role never sees a model, the trainer's included
        seen = plant_role.declare_subscriber(keys.MODELS_PATTERN, zenoh.handlers.FifoChannel(16))
        time.sleep(0.3)
        with session_as(secured, "trainer") as trainer, serve_bundle(trainer, "m-good", signed):
            wait_for(lambda: _stats(experiment, ROBOT, "policy")["model_id"] == "m-good", 30, "the policy's model")
            assert seen.try_recv() is None
            assert [r for r in plant_role.get(keys.LATEST_MODEL_KEY, timeout=2.0) if r.ok] == []


@pytest.mark.slow
def test_a_plant_credential_cannot_cut_a_demonstration_short(secured):
    """Issue #31: a goal naming the running episode, sent after 3 steps with a made-up seq, ended the recording
    (complete, goal, usable). With the robot's own plant login it names no pose of the episode and is dropped;
    with another robot's plant login the router refuses it."""
    with session_as(secured, "experiment") as experiment, session_as(secured, "teleop") as teleop, \
            session_as(secured, "plant") as own_plant, session_as(secured, "plant", IMITATOR) as other_plant:
        events = experiment.declare_subscriber(keys.events_key(ROBOT), zenoh.handlers.FifoChannel(64))
        reply = run_reset(experiment)
        episode = reply.pose.episode
        for seq in range(3):
            teleop.put(keys.cmd_key(ROBOT), messages.encode(messages.ModeCommand(robot=ROBOT, episode=episode,
                                                                                 pose_seq=seq, seq=seq + 1,
                                                                                 stamp=time.time(), mode=gait.HS,
                                                                                 source="operator")))
            wait_for(lambda: _stats(experiment, ROBOT, "plant")["pose_seq"] == seq + 1, 10, f"step {seq + 1}")
        recording = wait_for(lambda: (s := _stats(experiment, ROBOT, "logger"))["recording"] and s, 10,
                             "the logger to record the episode")

        def goals_heard() -> list:  # the plant's own events are its watchdog's (it waits for a fourth command)
            heard = []
            while (sample := events.try_recv()) is not None:
                heard.append(messages.decode(sample.payload.to_bytes(), messages.Event))
            return [event for event in heard if event.kind == "goal"]

        assert goals_heard() == []
        for detail in ({"steps": 3}, {"steps": 3, "pose_seq": 1000}):
            goal = messages.Event(robot=ROBOT, episode=episode, seq=1000, stamp=time.time(), kind="goal", detail=detail)
            other_plant.put(keys.events_key(ROBOT), messages.encode(goal))  # refused by the router
        time.sleep(1.0)
        assert goals_heard() == []  # nothing of hex2's plant reached a subscriber of hex1's events
        assert _stats(experiment, ROBOT, "logger")["outcomes_dropped"] == {}
        for detail in ({"steps": 3}, {"steps": 3, "pose_seq": 1000}, {"steps": 3, "pose_seq": 1}):
            own_plant.put(keys.events_key(ROBOT), messages.encode(
                messages.Event(robot=ROBOT, episode=episode, seq=1000, stamp=time.time(), kind="goal", detail=detail)))
        logger = wait_for(lambda: (s := _stats(experiment, ROBOT, "logger"))["outcomes_dropped"].get(
            "outcome_behind_pose") and s, 10, "the logger to drop the forged outcomes")
        assert logger["outcomes_dropped"] == {"outcome_without_pose": 1, "outcome_behind_pose": 1}, logger
        time.sleep(1.0)  # longer than the logger's linger: a goal it accepted would have finished the file
        logger = _stats(experiment, ROBOT, "logger")
        assert logger["recording"] == recording["recording"] and logger["finished"] == recording["finished"], logger
        listed = [d for reply in query_json(experiment, keys.DEMOS_KEY) for d in reply if d.get("episode") == episode]
        assert not any(d["complete"] for d in listed), listed  # nothing usable was made of it
        events.undeclare()


@pytest.mark.slow
def test_forged_or_tampered_models_are_refused_and_the_robot_drives_on(secured, bundle):
    with session_as(secured, "experiment") as experiment, session_as(secured, "trainer") as trainer:
        with serve_bundle(trainer, "m-good", secured.secrets.signer().sign("m-good", bundle, sequence=1)):
            wait_for(lambda: _stats(experiment, ROBOT, "policy")["model_id"] == "m-good", 30, "the signed model")
        forged = ModelSigner(generate_key_pair()[0]).sign("m-forged", bundle, sequence=2)
        envelope = msgpack.unpackb(secured.secrets.signer().sign("m-tampered", bundle, sequence=2))
        envelope["bundle"] = envelope["bundle"][:-1] + bytes([envelope["bundle"][-1] ^ 1])
        tampered = msgpack.packb(envelope, use_bin_type=True)
        for model_id, blob in (("m-forged", forged), ("m-tampered", tampered), ("m-unsigned", bundle)):
            trainer.put(keys.model_key(model_id), blob, attachment=_announce(model_id, blob))
        policy = wait_for(lambda: (s := _stats(experiment, ROBOT, "policy"))["counters"].get("models_rejected", 0)
                          >= 3 and s, 30, "three refusals")
        assert policy["model_id"] == "m-good" and policy["counters"]["models_loaded"] == 1
        episode = run_episode(experiment, IMITATOR, "default", seed=5, timeout=90.0)
        assert episode.commands and all(c.source == "policy" for c in episode.commands)
        assert episode.outcome.kind in ("goal", "collision", "help", "timeout")
        assert _stats(experiment, ROBOT, "policy")["model_id"] == "m-good"


@pytest.mark.slow
def test_an_old_signed_model_sent_again_is_refused_and_only_a_signed_rollback_goes_back(secured, bundle):
    signer = secured.secrets.signer()
    old, new = signer.sign("m-old", bundle, sequence=10), signer.sign("m-new", bundle, sequence=20)
    with session_as(secured, "experiment") as experiment, session_as(secured, "trainer") as trainer:
        with serve_bundle(trainer, "m-old", old):
            wait_for(lambda: _stats(experiment, ROBOT, "policy")["model_id"] == "m-old", 30, "the first model")
        trainer.put(keys.model_key("m-new"), new, attachment=_announce("m-new", new))
        wait_for(lambda: _stats(experiment, ROBOT, "policy")["model_id"] == "m-new", 10, "the newer model")
        trainer.put(keys.model_key("m-old"), old, attachment=_announce("m-old", old))  # the replay
        policy = wait_for(lambda: (s := _stats(experiment, ROBOT, "policy"))["counters"].get("models_not_newer")
                          and s, 10, "the replay's refusal")
        assert policy["model_id"] == "m-new" and policy["counters"]["models_loaded"] == 2
        episode = run_episode(experiment, IMITATOR, "default", seed=5, timeout=90.0)
        assert episode.commands and {b.model_id for b in episode.beliefs} == {"m-new"}
        rollback = signer.sign("m-old", bundle, sequence=30, rollback_of="m-new")
        trainer.put(keys.model_key("m-old"), rollback, attachment=_announce("m-old", rollback))
        policy = wait_for(lambda: (s := _stats(experiment, ROBOT, "policy"))["model_id"] == "m-old" and s, 10,
                          "the rollback")
        assert policy["counters"]["models_rolled_back"] == 1 and policy["model_sequence"] == 30


@pytest.mark.slow
def test_a_thousand_hostile_payloads_per_key_from_authorised_clients_leave_every_service_running(secured):
    rng = random.Random(7)
    with session_as(secured, "experiment") as experiment:
        for role in ROLES.values():
            with session_as(secured, role.name, ROBOT) as sender:
                for pattern in role.puts:
                    key = pattern.replace("*", ROBOT if pattern != keys.MODELS_PATTERN else "m-hostile")
                    for i in range(1000):
                        payload = rng.randbytes(rng.randrange(0, 512))
                        attachment = _announce("m-hostile", payload) if i % 2 else None
                        sender.put(key, payload, attachment=attachment)
        time.sleep(1.0)
        assert {"plant", "logger", "policy"} <= alive_services(experiment, ROBOT)
        rejected = {name: _stats(experiment, ROBOT, name)["rejected_total"] for name in ("plant", "logger", "policy")}
        assert all(count > 0 for count in rejected.values()), rejected


@pytest.mark.slow
def test_tls_and_mutual_tls(tmp_path):
    secrets = LocalSecrets.create(tmp_path / "secrets", tls=True, mtls=True)
    endpoint = f"tls/127.0.0.1:{free_port()}"
    with Supervisor(endpoint, ROBOT, tmp_path, secrets=secrets, echo=False) as group:
        group.start(["router", "plant"])
        group.wait_alive(30)  # the launcher's own session: TLS with its client certificate
        with zenoh.open(client_config([endpoint], wait_seconds=10.0, auth=secrets.auth("view"))) as view:
            assert "plant" in alive_services(view, ROBOT)
        plain = secrets.auth("view")
        without_certificate = type(plain)(user=plain.user, password=plain.password, root_ca=plain.root_ca, mtls=True)
        with pytest.raises(zenoh.ZError):
            zenoh.open(client_config([endpoint], wait_seconds=2.0, auth=without_certificate))
        other = LocalSecrets.create(tmp_path / "other", tls=True, mtls=True).auth("view")
        foreign = type(plain)(user=plain.user, password=plain.password, root_ca=plain.root_ca,
                              certificate=other.certificate, private_key=other.private_key, mtls=True)
        with pytest.raises(zenoh.ZError):  # a client certificate of another CA
            zenoh.open(client_config([endpoint], wait_seconds=2.0, auth=foreign))
        with pytest.raises(zenoh.ZError):  # plain TCP to a TLS listener
            zenoh.open(client_config([endpoint.replace("tls/", "tcp/")], wait_seconds=2.0, auth=plain))


@pytest.mark.slow
def test_the_trainer_wants_a_token_beyond_loopback_and_for_every_write(tmp_path):
    secrets = LocalSecrets.create(tmp_path / "secrets")
    base = {key: value for key, value in os.environ.items() if not key.startswith("MIMIC_")}
    base |= {"MIMIC_DATA_DIR": str(tmp_path), "MIMIC_ZENOH_CONNECT": "", "PYTHONUNBUFFERED": "1"}
    refused = subprocess.run([sys.executable, "-m", "services.trainer"], env=base | {"MIMIC_HOST": "0.0.0.0"},
                             capture_output=True, text=True, timeout=60)
    assert refused.returncode != 0 and "beyond loopback" in refused.stderr
    port = free_port()
    env = base | {"MIMIC_HOST": "0.0.0.0", "MIMIC_PORT": str(port),
                  "MIMIC_TRAINER_TOKEN_FILE": str(secrets.directory / "trainer.token")}
    trainer = subprocess.Popen([sys.executable, "-m", "services.trainer"], env=env, stdout=subprocess.DEVNULL,
                               stderr=subprocess.DEVNULL)
    try:
        url = f"http://127.0.0.1:{port}"
        wait_for(lambda: _healthy(url), 30, "the trainer")
        assert httpx.post(f"{url}/v1/training-jobs", json={}).status_code == 401
        assert httpx.get(f"{url}/v1/demos").status_code == 401  # beyond loopback, reads want the token too
        assert httpx.get(f"{url}/v1/demos", headers={"Authorization": f"Bearer {secrets.trainer_token}"}
                         ).status_code == 200
        assert httpx.post(f"{url}/v1/training-jobs", json={},
                          headers={"Authorization": "Bearer wrong"}).status_code == 401
        accepted = httpx.post(f"{url}/v1/training-jobs", json={"demos": []},
                              headers={"Authorization": f"Bearer {secrets.trainer_token}"})
        assert accepted.status_code != 401, accepted.text
    finally:
        trainer.terminate()
        trainer.wait(10)


def _healthy(url: str) -> bool:
    try:
        return httpx.get(f"{url}/healthz").status_code == 200
    except httpx.TransportError:
        return False


def test_a_service_refuses_to_start_on_a_secret_others_may_read(tmp_path):
    """As ssh refuses a private key others may read: the plant exits at once, naming the file and the fix."""
    secrets = LocalSecrets.create(tmp_path / "secrets", robots=[ROBOT])
    base = {key: value for key, value in os.environ.items() if not key.startswith("MIMIC_")}
    env = base | secrets.child_env("plant", ROBOT) | {"MIMIC_ZENOH_CONNECT": f"tcp/127.0.0.1:{free_port()}",
                                                      "MIMIC_ROBOT": ROBOT, "PYTHONUNBUFFERED": "1"}
    credentials = secrets.directory / f"plant-{ROBOT}.credentials"
    credentials.chmod(0o644)
    refused = subprocess.run([sys.executable, "-m", "services.plant"], env=env, capture_output=True, text=True,
                             timeout=60)
    assert refused.returncode != 0
    assert f"permissions 0644 for '{credentials}' are too open" in refused.stderr
    assert f"chmod 600 {credentials}" in refused.stderr

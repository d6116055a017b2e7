"""The security pieces without a network: the access-control policy rendered from the role table, signed model
bundles, bus credentials from the environment, the secrets directory and the trainer's refusal to start open."""

from __future__ import annotations

import json
import stat
from pathlib import Path

import msgpack
import pytest
from pydantic import ValidationError

from services.security import roles
from services.security.auth import BusAuth, read_credentials
from services.security.local import LocalSecrets
from services.security import signing
from services.security.signing import (MAX_SIGNED_BYTES, ModelSigner, ModelVerifier, OpenedBundle, SignatureError,
                                          fresh_sequence, generate_key_pair)
from services.trainer.settings import TrainerSettings

ROOT = Path(__file__).resolve().parents[2]
BUNDLE = msgpack.packb({"schema": "mimic.model-bundle", "version": 2, "model": b"\x01" * 500}, use_bin_type=True)


def test_deploy_acl_is_the_role_table_rendered():
    assert (ROOT / "deploy" / "acl.json5").read_text() == roles.render_acl()


def test_the_policy_denies_by_default_and_gives_each_role_only_its_own_rows():
    acl = roles.access_control(["hex1"])
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    rules = {rule["id"]: rule for rule in acl["rules"]}
    assert all(rule["permission"] == "allow" for rule in rules.values())
    by_login = {policy["subjects"][0]: [rules[r] for r in policy["rules"]] for policy in acl["policies"]}
    # the plant and the teleop log in once per robot
    by_role = {login.removesuffix("-hex1"): rules_of for login, rules_of in by_login.items()}
    assert set(by_login) == set(roles.identities(["hex1"])) == {s["id"] for s in acl["subjects"]} - {
        roles.ROUTER_CERTIFICATE}
    assert set(by_role) == set(roles.ROLES)
    # a linked router, logged in or known by its certificate, is allowed everything; no other role is
    relays = {role for role, rules_of in by_role.items() if any("**" in rule["key_exprs"] and "put" in rule["messages"]
                                                                 for rule in rules_of)}
    assert relays == {"router"}
    assert {s for p in acl["policies"] for s in p["subjects"] if p["id"] == "router"} == {"router",
                                                                                         roles.ROUTER_CERTIFICATE}

    def allowed(role: str, message: str, flow: str) -> set[str]:
        return {key for rule in by_role[role] if message in rule["messages"] and flow in rule["flows"]
                for key in rule["key_exprs"]}

    # only the teleop and the policy may command a robot; only the trainer may publish a model
    def own(key: str) -> str:
        return key.replace("/*/", "/hex1/")

    assert {r for r in roles.ROLES if own(roles.COMMANDS) in allowed(r, "put", "ingress")
            or roles.COMMANDS in allowed(r, "put", "ingress")} == {"teleop", "policy"}
    assert {r for r in roles.ROLES if "mimic/models/*" in allowed(r, "put", "ingress")} == {"trainer"}
    assert {r for r in roles.ROLES if "mimic/models/*" in allowed(r, "declare_queryable", "ingress")} == {"trainer"}
    assert {r for r in roles.ROLES if own(roles.EVENTS) in allowed(r, "put", "ingress")} == {"plant"}
    assert {r for r in roles.ROLES if own(roles.RESETS) in allowed(r, "declare_queryable", "ingress")} == {"plant"}
    # a robot's plant and teleop name none but their own robot's keys (besides every login's common rules)
    for role in ("plant", "teleop"):
        exprs = {key for rule in by_role[role] if not rule["id"].startswith("any:") for key in rule["key_exprs"]}
        assert exprs and all(key.startswith("mimic/hex1/") for key in exprs), (role, exprs)
    # the plant never receives a model; the view puts nothing and serves nothing but its stats
    assert "mimic/models/*" not in allowed("plant", "put", "egress")
    assert allowed("view", "put", "ingress") == set()
    assert allowed("view", "declare_queryable", "ingress") == {"mimic/*/stats/view"}
    # it asks only the plants, for the running episode (a view or bridge restarted mid-episode)
    assert allowed("view", "query", "ingress") == {"mimic/*/plant/episode", "mimic/*/plant/history"}
    # a role declares only its own liveliness token (and a policy worker its fleet token, the view role the
    # Foxglove bridge's)
    for name in set(roles.ROLES) - {"router"}:
        extra = {"policy": {"mimic/fleet/policy/*"}, "view": {"mimic/*/alive/foxglove_bridge"}}.get(name, set())
        robot = "hex1" if roles.ROLES[name].per_robot else "*"
        assert allowed(name, "liveliness_token", "ingress") == {f"mimic/{robot}/alive/{name}"} | extra


def test_each_robot_has_its_own_plant_and_teleop_login_allowed_its_own_keys_only():
    acl = roles.access_control(["hex1", "hex2"])
    rules = {rule["id"]: rule for rule in acl["rules"]}
    for robot, other in (("hex1", "hex2"), ("hex2", "hex1")):
        for role in ("plant", "teleop"):
            [policy] = [p for p in acl["policies"] if p["subjects"] == [f"{role}-{robot}"]]
            exprs = {key for rule_id in policy["rules"] if not rule_id.startswith("any:")
                     for key in rules[rule_id]["key_exprs"]}
            assert all(key.startswith(f"mimic/{robot}/") for key in exprs) and not any(other in k for k in exprs)
    assert {"usernames": ["plant"]} not in [{k: v for k, v in s.items() if k != "id"} for s in acl["subjects"]]
    assert roles.identity("plant", "hex2") == "plant-hex2" and roles.identity("trainer", "hex2") == "trainer"
    with pytest.raises(ValueError, match="once per robot"):
        roles.identity("teleop")


def test_a_signed_bundle_opens_and_every_tampering_is_refused():
    private, public = generate_key_pair()
    signer, verifier = ModelSigner(private), ModelVerifier(public)
    blob = signer.sign("m-1", BUNDLE, sequence=7)
    assert verifier.open("m-1", blob) == OpenedBundle(BUNDLE, 7, None)
    envelope = msgpack.unpackb(blob)
    with pytest.raises(SignatureError, match="announced as"):
        verifier.open("m-2", blob)  # replayed under another id
    tampered = dict(envelope, bundle=BUNDLE[:-1] + b"\x02")
    with pytest.raises(SignatureError, match="does not match"):
        verifier.open("m-1", msgpack.packb(tampered, use_bin_type=True))
    for field, value in (("sequence", 8), ("rollback_of", "m-0")):  # an old signature passed off as newer
        with pytest.raises(SignatureError, match="does not match"):
            verifier.open("m-1", msgpack.packb(dict(envelope, **{field: value}), use_bin_type=True))
    other = ModelSigner(generate_key_pair()[0]).sign("m-1", BUNDLE, sequence=7)
    with pytest.raises(SignatureError, match="not the trusted"):
        verifier.open("m-1", other)
    forged_id = dict(msgpack.unpackb(other), key_id=envelope["key_id"])
    with pytest.raises(SignatureError, match="does not match"):
        verifier.open("m-1", msgpack.packb(forged_id, use_bin_type=True))
    with pytest.raises(SignatureError, match="malformed"):
        verifier.open("m-1", msgpack.packb(dict(envelope, extra=1), use_bin_type=True))
    for bad in (0, -1, True, "7"):
        with pytest.raises(SignatureError, match="sequence"):
            verifier.open("m-1", msgpack.packb(dict(envelope, sequence=bad), use_bin_type=True))
    with pytest.raises(SignatureError, match="cap"):
        verifier.open("m-1", bytes(MAX_SIGNED_BYTES + 1))
    rollback = verifier.open("m-1", signer.sign("m-1", BUNDLE, sequence=9, rollback_of="m-2"))
    assert (rollback.sequence, rollback.rollback_of) == (9, "m-2")
    with pytest.raises(ValueError, match="positive integer"):
        signer.sign("m-1", BUNDLE, sequence=0)
    assert fresh_sequence(after=10**18) == 10**18 + 1 and fresh_sequence() > 1_700_000_000 * 10**6


def test_a_version_1_signature_has_no_sequence_and_is_refused_unless_unsigned_models_are_allowed():
    private, public = generate_key_pair()
    signer = ModelSigner(private)
    old = signing._signed_bytes(1, "m-1", BUNDLE)
    blob = msgpack.packb({"format": signing.FORMAT, "version": 1, "key_id": signer.key_id, "model_id": "m-1",
                          "bundle": BUNDLE, "signature": signer._key.sign(old)}, use_bin_type=True)
    with pytest.raises(SignatureError, match="version 1 carries no sequence"):
        ModelVerifier(public).open("m-1", blob)
    assert ModelVerifier(public, allow_unsigned=True).open("m-1", blob) == OpenedBundle(BUNDLE, None, None)


def test_unsigned_bundles_need_the_insecure_setting():
    _, public = generate_key_pair()
    with pytest.raises(SignatureError, match="unsigned"):
        ModelVerifier(public).open("m-1", BUNDLE)
    assert ModelVerifier(public, allow_unsigned=True).open("m-1", BUNDLE) == OpenedBundle(BUNDLE)
    with pytest.raises(ValueError, match="MIMIC_MODEL_VERIFY_KEY_FILE"):
        ModelVerifier(None)


def test_credentials_come_from_a_file_or_the_environment(tmp_path):
    path = tmp_path / "plant.credentials"
    path.write_text("plant:pw\n")
    path.chmod(0o600)
    assert read_credentials(path) == ("plant", "pw")
    assert BusAuth.from_env({"MIMIC_ZENOH_CREDENTIALS_FILE": str(path)}).user == "plant"
    assert BusAuth.from_env({"MIMIC_ZENOH_USER": "view", "MIMIC_ZENOH_PASSWORD": "x"}).password == "x"
    assert BusAuth.from_env({}) == BusAuth()
    with pytest.raises(ValueError, match="both"):
        BusAuth.from_env({"MIMIC_ZENOH_USER": "view"})
    path.write_text("no separator")
    with pytest.raises(ValueError, match="user:password"):
        read_credentials(path)
    auth = BusAuth(user="plant", password="pw", root_ca=tmp_path / "ca.pem")
    assert BusAuth.from_env(auth.env()) == auth


def test_the_secrets_directory_is_private_and_each_process_gets_only_its_own(tmp_path):
    secrets = LocalSecrets.create(tmp_path / "s", tls=True)
    for path in secrets.directory.rglob("*"):
        if path.is_file():
            assert stat.S_IMODE(path.stat().st_mode) == 0o600, path
    users = dict(line.split(":", 1) for line in (secrets.directory / "users.txt").read_text().split())
    assert set(users) == set(roles.identities(roles.DEFAULT_ROBOTS)) and len(set(users.values())) == len(users)
    assert secrets.robots == list(roles.DEFAULT_ROBOTS)
    plant = secrets.child_env("plant", "hex2")
    assert read_credentials(Path(plant["MIMIC_ZENOH_CREDENTIALS_FILE"]))[0] == "plant-hex2"
    assert secrets.auth("teleop", "hex1").user == "teleop-hex1" and secrets.auth("trainer", "hex1").user == "trainer"
    with pytest.raises(FileNotFoundError, match="no login 'plant-hex9'"):
        secrets.child_env("plant", "hex9")
    assert plant["MIMIC_MODEL_SIGNING_KEY_FILE"] == plant["MIMIC_TRAINER_TOKEN_FILE"] == ""
    assert secrets.child_env("policy")["MIMIC_MODEL_VERIFY_KEY_FILE"].endswith("model-verify.pub")
    assert secrets.child_env("policy")["MIMIC_MODEL_SIGNING_KEY_FILE"] == ""
    trainer = secrets.child_env("trainer")
    assert trainer["MIMIC_MODEL_SIGNING_KEY_FILE"] and trainer["MIMIC_TRAINER_TOKEN_FILE"]
    router = secrets.child_env("router")
    assert router["MIMIC_ZENOH_USERS_FILE"] and router["MIMIC_ZENOH_ACL_FILE"] and not router["MIMIC_ZENOH_USER"]
    assert router["MIMIC_ZENOH_TLS_CERTIFICATE"].endswith("router.pem")
    assert json.loads(Path(router["MIMIC_ZENOH_ACL_FILE"]).read_text().split("\n", 3)[3]) == roles.access_control()
    assert LocalSecrets.load(secrets.directory).trainer_token == secrets.trainer_token
    (secrets.directory / "view.credentials").unlink()
    with pytest.raises(FileNotFoundError, match="view.credentials"):
        LocalSecrets.load(secrets.directory)


def test_the_trainer_refuses_to_listen_beyond_loopback_without_a_token(tmp_path):
    with pytest.raises(ValidationError, match="beyond loopback"):
        TrainerSettings(host="0.0.0.0", zenoh_connect="")
    token = tmp_path / "token"
    token.write_text("t0ken\n")
    token.chmod(0o600)
    assert TrainerSettings(host="0.0.0.0", zenoh_connect="", trainer_token_file=token).trainer_token.get_secret_value() \
        == "t0ken"
    assert TrainerSettings(host="127.0.0.1", zenoh_connect="").trainer_token is None
    token.write_text("\n")
    with pytest.raises(ValidationError, match="empty"):
        TrainerSettings(zenoh_connect="", trainer_token_file=token)
    with pytest.raises(ValidationError, match="signing key"):
        TrainerSettings()  # on the bus, models must be signed unless the insecure setting says otherwise
    assert TrainerSettings(insecure_unsigned_models=True).model_signing_key_file is None


def test_a_rotation_over_a_world_readable_folder_leaves_every_path_private(tmp_path):
    """Issue #31: `mimic secrets --force` over a folder made world-readable kept 0644 files and 0755 folders."""
    from services.cli import main as mimic

    out = tmp_path / "secrets"
    assert mimic(["secrets", "--out", str(out), "--tls", "--robots", "hex1,hex2"]) == 0
    for path in [out, *out.rglob("*")]:
        path.chmod(0o755 if path.is_dir() else 0o644)
    (out / "plant.credentials").write_text("plant:left-from-an-older-layout\n")
    assert mimic(["secrets", "--out", str(out), "--tls", "--robots", "hex1,hex2,hex3", "--force"]) == 0
    paths = [out, *out.rglob("*")]
    assert len(paths) > 30
    for path in paths:
        assert stat.S_IMODE(path.stat().st_mode) == (0o700 if path.is_dir() else 0o600), path
    assert not (out / "plant.credentials").exists()  # a login no router knows any more is gone
    assert LocalSecrets.load(out).robots == ["hex1", "hex2", "hex3"]


def test_load_or_create_over_an_open_folder_makes_it_private_and_load_refuses_an_open_secret(tmp_path):
    folder = tmp_path / "secrets"
    folder.mkdir(mode=0o755)
    folder.chmod(0o755)
    secrets = LocalSecrets.load_or_create(folder, ["hex4"])
    assert stat.S_IMODE(folder.stat().st_mode) == 0o700 and secrets.robots == ["hex4"]
    secrets.add_robots(["hex4", "hex5"])
    assert LocalSecrets.load(folder).robots == ["hex4", "hex5"]
    assert stat.S_IMODE((folder / "plant-hex5.credentials").stat().st_mode) == 0o600
    (folder / "model-signing.key").chmod(0o640)
    with pytest.raises(ValueError, match=r"permissions 0640 for '.*model-signing.key' are too open.*chmod 600"):
        LocalSecrets.load_or_create(folder)


def test_every_secret_a_service_reads_must_be_private(tmp_path):
    secrets = LocalSecrets.create(tmp_path / "s", tls=True, mtls=True, robots=["hex1"])
    env = secrets.child_env("plant", "hex1")
    assert BusAuth.from_env(env).user == "plant-hex1"
    for name, variable in (("plant-hex1.credentials", "MIMIC_ZENOH_CREDENTIALS_FILE"),
                           ("tls/plant-hex1.key", "MIMIC_ZENOH_TLS_PRIVATE_KEY")):
        path = secrets.directory / name
        assert env[variable] == str(path)
        path.chmod(0o604)
        with pytest.raises(ValueError, match=f"permissions 0604 for '{path}' are too open: .*; chmod 600 {path}"):
            BusAuth.from_env(env)
        path.chmod(0o600)
    router = secrets.child_env("router")
    (secrets.directory / "users.txt").chmod(0o660)
    with pytest.raises(ValueError, match="users.txt' are too open"):
        BusAuth.from_env(router)
    trainer = secrets.child_env("trainer")
    (secrets.directory / "model-signing.key").chmod(0o644)
    with pytest.raises(ValidationError, match="model-signing.key' are too open"):
        TrainerSettings(zenoh_connect="", model_signing_key_file=trainer["MIMIC_MODEL_SIGNING_KEY_FILE"])


def test_mimic_secrets_owner_gives_every_path_to_that_user(tmp_path, monkeypatch):
    from services.cli import main as mimic

    given = []
    monkeypatch.setattr("os.chown", lambda path, uid, gid: given.append((Path(path), uid, gid)))
    out = tmp_path / "secrets"
    assert mimic(["secrets", "--out", str(out), "--owner", "1000"]) == 0
    assert {path for path, _, _ in given} == {out, *out.rglob("*")} and {(u, g) for _, u, g in given} == {(1000, 1000)}
    with pytest.raises(SystemExit):
        mimic(["secrets", "--out", str(out), "--force", "--owner", "me"])


def test_mimic_up_makes_the_trial_robots_logins_and_evaluate_refuses_a_trial_robot_without_one(tmp_path):
    from services.experiment.runner import EvaluationOptions, run_evaluation, stack_robots

    secrets = LocalSecrets.load_or_create(tmp_path / "up" / "secrets", stack_robots("hex7"))  # as `mimic up`
    assert {"hex7", "hex7-bayes", "hex7-knn", "hex7-fresh"} <= set(secrets.robots)
    LocalSecrets.create(tmp_path / "secrets", robots=["hex1"])  # made by an earlier `mimic secrets`
    with pytest.raises(RuntimeError, match=r"no plant login for \['hex1-bayes'\]: start `mimic up --robot hex1"):
        run_evaluation(EvaluationOptions(model_id="m-1", policies=("bayes",), data=tmp_path))

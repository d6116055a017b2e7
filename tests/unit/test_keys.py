"""Key space: every key function, wildcards, id validation and parsing."""

import pytest

from shared import keys


def test_per_robot_keys():
    assert keys.pose_key("hex1") == "mimic/hex1/mocap/pose"
    assert keys.cmd_key("hex1") == "mimic/hex1/cmd/mode"
    assert keys.events_key("hex1") == "mimic/hex1/events"
    assert keys.reset_key("hex1") == "mimic/hex1/plant/reset"
    assert keys.belief_key("hex1") == "mimic/hex1/policy/belief"
    assert keys.alive_key("hex1", "plant") == "mimic/hex1/alive/plant"
    assert keys.stats_key("hex1", "logger") == "mimic/hex1/stats/logger"


def test_fleet_keys():
    assert keys.model_key("m-2024.01_a") == "mimic/models/m-2024.01_a"
    assert keys.LATEST_MODEL_KEY == "mimic/models/latest"
    assert keys.DEMOS_KEY == "mimic/demos"
    assert keys.MODELS_PATTERN == "mimic/models/*"


def test_wildcards_serve_many_robots():
    assert keys.pose_key(keys.ANY_ROBOT) == "mimic/*/mocap/pose"
    assert keys.cmd_key(keys.ANY_ROBOT) == "mimic/*/cmd/mode"
    assert keys.alive_key(keys.ANY_ROBOT, "*") == "mimic/*/alive/*"
    assert keys.alive_key("hex1", "*") == "mimic/hex1/alive/*"


@pytest.mark.parametrize(
    "bad", ["", "a*", "**", "a$b", "a/b", "a#", "a?", "a b", " a", "a\n", "@a", "-a", "x" * 65, "models", "demos"]
)
def test_bad_robot_ids_raise(bad):
    with pytest.raises(ValueError, match="robot id"):
        keys.pose_key(bad)


@pytest.mark.parametrize("bad", [None, 3, b"hex1", ["hex1"]])
def test_non_string_robot_ids_raise(bad):
    with pytest.raises(ValueError, match="must be a str"):
        keys.validate_robot(bad)


def test_bad_service_and_model_ids_raise():
    with pytest.raises(ValueError, match="service name"):
        keys.alive_key("hex1", "pl*nt")
    with pytest.raises(ValueError, match="model id"):
        keys.model_key("a/b")
    with pytest.raises(ValueError, match="reserved"):
        keys.model_key("latest")


def test_robot_of_round_trips_every_key():
    for make in (keys.pose_key, keys.cmd_key, keys.events_key, keys.reset_key, keys.belief_key):
        assert keys.robot_of(make("r-7")) == "r-7"
    assert keys.robot_of(keys.alive_key("r-7", "teleop")) == "r-7"
    assert keys.service_of_alive(keys.alive_key("r-7", "teleop")) == "teleop"


@pytest.mark.parametrize("bad", ["mimic", "mimic/hex1", "other/hex1/cmd/mode", "mimic/*/cmd/mode", "mimic/models/x", 5])
def test_robot_of_rejects_foreign_keys(bad):
    with pytest.raises(ValueError):
        keys.robot_of(bad)


def test_service_of_alive_rejects_other_keys():
    with pytest.raises(ValueError, match="liveliness key"):
        keys.service_of_alive(keys.pose_key("hex1"))


def test_worker_keys():
    assert keys.worker_key("w1") == "mimic/fleet/policy/w1"
    assert keys.worker_key("*") == "mimic/fleet/policy/*"
    assert keys.worker_of("mimic/fleet/policy/w1") == "w1"
    for bad in ("mimic/fleet/policy/", "mimic/fleet/policy/a/b", "mimic/w1/alive/policy", None):
        with pytest.raises(ValueError):
            keys.worker_of(bad)
    with pytest.raises(ValueError):
        keys.worker_key("w/1")
    with pytest.raises(ValueError, match="reserved"):
        keys.pose_key("fleet")  # no robot may shadow the fleet keys

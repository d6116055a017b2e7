"""The Zenoh key space of mimic: one function per key, so no service spells a key by hand.

    from shared import keys
    keys.pose_key("hex1")          # 'mimic/hex1/mocap/pose'
    keys.pose_key(keys.ANY_ROBOT)  # 'mimic/*/mocap/pose', for a subscriber serving every robot
    keys.robot_of("mimic/hex1/cmd/mode")  # 'hex1'

Identity (robot, service, model id) lives in the key; sequence numbers and stamps travel in the message.
Ids are validated so that no id can smuggle a wildcard (``*``), a verbatim chunk (``@``, ``$``), a separator
or whitespace into a key expression: a bad id raises ``ValueError``.
"""

from __future__ import annotations

import re

ROOT = "mimic"
#: pass as ``robot`` to any per-robot key function to get the pattern matching every robot
ANY_ROBOT = "*"
#: ids that would collide with the fleet-wide keys ``mimic/models/...``, ``mimic/demos`` and ``mimic/fleet/...``
RESERVED_ROBOT_IDS = frozenset({"models", "demos", "fleet"})
#: model id reserved for the "latest model" key
LATEST_MODEL_ID = "latest"

#: a robot, episode, model or job id: a safe Zenoh key chunk and file name (anchored, for regex and JSON Schema users)
ID_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_.\-]{0,63}$"
_ID_RE = re.compile(ID_PATTERN)
_ID_RULE = "1-64 characters from [A-Za-z0-9_.-], starting with a letter or digit"

DEMOS_KEY = f"{ROOT}/demos"
MODELS_PATTERN = f"{ROOT}/models/*"
LATEST_MODEL_KEY = f"{ROOT}/models/{LATEST_MODEL_ID}"


def validate_id(value: object, what: str = "robot id") -> str:
    """Return ``value`` if it is a safe key chunk, else raise ``ValueError`` saying why."""
    if not isinstance(value, str):
        raise ValueError(f"{what} must be a str, got {type(value).__name__}")
    if not _ID_RE.fullmatch(value):
        raise ValueError(f"invalid {what} {value!r}: expected {_ID_RULE}")
    return value


def validate_robot(robot: object) -> str:
    """A robot id: a safe key chunk that is not one of the fleet-wide words."""
    validate_id(robot, "robot id")
    if robot in RESERVED_ROBOT_IDS:
        raise ValueError(f"invalid robot id {robot!r}: reserved words are {sorted(RESERVED_ROBOT_IDS)}")
    return robot  # type: ignore[return-value]


def _robot_chunk(robot: str) -> str:
    return robot if robot == ANY_ROBOT else validate_robot(robot)


def _robot_key(robot: str, *suffix: str) -> str:
    return "/".join((ROOT, _robot_chunk(robot), *suffix))


def pose_key(robot: str) -> str:
    """Motion-capture pose of ``robot`` (published by the plant)."""
    return _robot_key(robot, "mocap", "pose")


def cmd_key(robot: str) -> str:
    """Mode commands for ``robot`` (teleop or policy)."""
    return _robot_key(robot, "cmd", "mode")


def events_key(robot: str) -> str:
    """Plant events of ``robot``: reset, goal, collision, help, timeout, watchdog."""
    return _robot_key(robot, "events")


def reset_key(robot: str) -> str:
    """Queryable of the plant that starts a new episode."""
    return _robot_key(robot, "plant", "reset")


def episode_key(robot: str) -> str:
    """Queryable of the plant that answers the running episode's ``reset`` event (for a follower that starts
    mid-episode)."""
    return _robot_key(robot, "plant", "episode")


def history_key(robot: str) -> str:
    """Queryable of the plant that answers the running episode so far: its ``reset`` event, its poses and its
    other events (an observer restarted mid-episode draws it from the start)."""
    return _robot_key(robot, "plant", "history")


def course_key(robot: str) -> str:
    """Queryable of the plant that answers the map of the course its episode runs on (a ``CourseMap``)."""
    return _robot_key(robot, "plant", "course")


def belief_key(robot: str) -> str:
    """Particle-filter belief of the policy driving ``robot``."""
    return _robot_key(robot, "policy", "belief")


def alive_key(robot: str, service: str) -> str:
    """Liveliness token of ``service`` serving ``robot``; ``service`` may be ``*``."""
    chunk = service if service == "*" else validate_id(service, "service name")
    return _robot_key(robot, "alive", chunk)


def stats_key(robot: str, service: str) -> str:
    """Queryable of ``service``'s counters (received, rejected, ...); ``service`` may be ``*``."""
    chunk = service if service == "*" else validate_id(service, "service name")
    return _robot_key(robot, "stats", chunk)


def model_key(model_id: str) -> str:
    """Announcement of one trained model."""
    validate_id(model_id, "model id")
    if model_id == LATEST_MODEL_ID:
        raise ValueError(f"model id {LATEST_MODEL_ID!r} is reserved for the latest-model key")
    return f"{ROOT}/models/{model_id}"


def worker_key(worker: str) -> str:
    """Liveliness token of policy worker ``worker`` (the live set shared/fleet.py assigns robots over); ``worker``
    may be ``*``."""
    chunk = worker if worker == "*" else validate_id(worker, "worker id")
    return f"{ROOT}/fleet/policy/{chunk}"


def worker_of(key: str) -> str:
    """The worker id in a worker liveliness key ``mimic/fleet/policy/<worker>``; ``ValueError`` otherwise."""
    prefix = worker_key("*").removesuffix("*")
    if not isinstance(key, str) or not key.startswith(prefix):
        raise ValueError(f"{key!r} is not a worker key: expected '{prefix}<worker>'")
    return validate_id(key.removeprefix(prefix), "worker id")


def robot_of(key: str) -> str:
    """The robot id inside a per-robot key such as ``mimic/hex1/mocap/pose``; ``ValueError`` otherwise."""
    if not isinstance(key, str):
        raise ValueError(f"key must be a str, got {type(key).__name__}")
    parts = key.split("/")
    if len(parts) < 3 or parts[0] != ROOT:
        raise ValueError(f"{key!r} is not a per-robot key: expected '{ROOT}/<robot>/...'")
    return validate_robot(parts[1])


def service_of_alive(key: str) -> str:
    """The service name in a liveliness key ``mimic/<robot>/alive/<service>``; ``ValueError`` otherwise."""
    robot_of(key)
    parts = key.split("/")
    if len(parts) != 4 or parts[2] != "alive":
        raise ValueError(f"{key!r} is not a liveliness key: expected '{ROOT}/<robot>/alive/<service>'")
    return validate_id(parts[3], "service name")

"""Wrote the recordings the old-format tests read (tests/unit/test_recordings.py, tests/unit/test_view.py): MCAP
files as the logger of main dbd993c wrote them, before the bus messages were declared once (Belief v4 with its
``majority`` field).

    python tests/data/recordings/record.py     # writes tests/data/recordings/*.mcap with the code it runs on

The committed files were written on dbd993c (the script then imported ``BayesConfig`` from services.policy);
run it again only on a commit whose format the tests should keep reading, and keep the files it replaces.

Two episodes on the default course with 20 % mocap dropout (poses without a measurement), written with the
logger's own ``EpisodeWriter``: ``demonstration`` (the expert teleop drives; cut by a 12-step limit, a timeout) and
``trial`` (the Bayesian policy service drives with the bundle of tests/data/replay/default-nominal.msgpack, its beliefs thinned to 4 particles
each to keep the file small). The plant, teleop and policy run in-process, fed each other's messages directly.
"""

from __future__ import annotations

import dataclasses
import logging
from pathlib import Path

import msgpack

from services.plant.service import Plant
from services.plant.sim import PlantConditions
from services.policy.service import PolicyService
from services.recordings import EpisodeWriter
from services.security.signing import ModelVerifier
from services.teleop.service import ExpertTeleop
from shared import keys, messages
from shared.policy import BayesConfig

HERE = Path(__file__).resolve().parent
REPLAY = HERE.parent / "replay" / "default-nominal.msgpack"
ROBOT = "hex1"
#: particles kept per belief (the policy sends up to messages.MAX_BELIEF_PARTICLES)
PARTICLES = 4
LOG = logging.getLogger("record")


def _key(message) -> str:
    return {messages.Pose: keys.pose_key, messages.ModeCommand: keys.cmd_key, messages.Event: keys.events_key,
            messages.Belief: keys.belief_key}[type(message)](ROBOT)


def record(name: str, seed: int, max_steps: int) -> Path:
    plant = Plant(ROBOT, "default", (0.002, 0.002, 0.01), max_steps, LOG, PlantConditions(dropout=0.2))
    first, reset = plant.reset(messages.ResetRequest(course="default", seed=seed))
    writer = EpisodeWriter(HERE, ROBOT, reset)
    def put(message) -> None:
        writer.add(_key(message), message, int(message.stamp * 1e9), int(message.stamp * 1e9))

    if name == "trial":
        bundle = msgpack.unpackb(REPLAY.read_bytes(), raw=False, strict_map_key=False)["bundle"]
        driver = PolicyService("bayes", {}, BayesConfig(), LOG, verifier=ModelVerifier(None, allow_unsigned=True))
        announcement = messages.encode(messages.ModelAnnouncement(model_id="replay-default", created=1.0,
                                                                  schema="bundle", size=len(bundle)))
        driver.on_model(keys.model_key("replay-default"), bundle, announcement)
    else:
        driver = ExpertTeleop(ROBOT, LOG)
    put(reset)
    put(first)
    answer = driver.on_event(reset) or driver.on_pose(first)
    end = None
    for _ in range(200):
        out = answer if isinstance(answer, list) else [answer] if answer is not None else []
        command = None
        for message in out:
            if isinstance(message, messages.Belief):
                thinned = message.particles[::max(len(message.particles) // PARTICLES, 1)][:PARTICLES]
                message = dataclasses.replace(message, particles=thinned)
            else:
                command = message
            put(message)
        if command is None:
            raise RuntimeError(f"{name}: no command for pose {plant.pose.seq}")
        pose, end = plant.command(command)
        put(pose)
        if end is not None:
            put(end)
            break
        answer = driver.on_pose(pose)
    path = writer.finish(end)
    return path.rename(HERE / f"{name}.mcap")


def main() -> int:
    for name, seed, max_steps in (("demonstration", 1, 12), ("trial", 2, 150)):
        path = record(name, seed, max_steps)
        print(f"{path.name}: {path.stat().st_size} bytes")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

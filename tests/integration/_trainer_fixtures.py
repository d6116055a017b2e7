"""Synthetic hexapod demonstrations written as real logger MCAP files, and small process helpers, for the
trainer's tests and its schemathesis bench."""

from __future__ import annotations

import os
import socket
import time
from pathlib import Path

import numpy as np

from services.launcher import free_port  # noqa: F401 (the tests' one free-port rule)
from services.recordings import DEMOS_SUBDIR, EpisodeWriter, read_recording
from services.trainer.jobs import fit_model_bundle
from shared import gait, keys, messages

#: straight, a left turn, straight under an obstacle, a right turn back, straight: every gait but LR
ROUTE = [gait.HS] * 5 + [gait.HF] * 3 + [gait.LS] * 4 + [gait.LF] * 2 + [gait.HR] * 3 + [gait.HS] * 4


def synthetic_demo(rng: np.random.Generator, route=ROUTE, start=(0.0, 0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """Poses Z (n + 1, 3) visited and commands C (n,) of the route walked with nominal steps plus slip."""
    Z = [np.asarray(start, dtype=float) + rng.normal(0.0, [0.01, 0.01, 0.02])]
    for mode in route:
        step = gait.nominal_pose(Z[-1], mode) + rng.normal(0.0, [0.005, 0.005, 0.01])
        step[2] = gait.wrap_angle(step[2])
        Z.append(step)
    return np.array(Z), np.array(route, dtype=int)


def write_demo(
    data_dir: Path, Z: np.ndarray, C: np.ndarray, outcome: str = "goal", robot: str = "hex1", episode: int = 0,
    course: str = "synthetic", seed: int | None = None,
) -> str:
    """Record (Z, C) as the logger would record the plant's episode ``synthetic-<episode>``: the reset pose,
    then for each step the command answering the pose and the pose it led to; returns the demo id. Read back,
    the demo holds the n pairs (Z[t], C[t]).

    ``outcome="incomplete"`` leaves the file without a clean end (``*.incomplete.mcap``).
    """
    clock = [1.0]
    episode_id = f"synthetic-{episode}"

    def stamp() -> float:
        clock[0] += 0.05
        return clock[0]

    def event(kind: str, seq: int) -> messages.Event:
        return messages.Event(robot=robot, episode=episode_id, seq=seq, stamp=stamp(), kind=kind,
                              detail={"course": course, **({} if seed is None else {"seed": seed})})

    reset = event("reset", 1)
    writer = EpisodeWriter(Path(data_dir) / DEMOS_SUBDIR / robot, robot, reset)

    def add(key: str, message) -> None:
        ns = int(message.stamp * 1e9)
        writer.add(key, message, ns, ns)

    add(keys.events_key(robot), reset)
    executed = [gait.HS, *(int(mode) for mode in C)]
    for t, pose in enumerate(Z):
        mode = executed[t]
        x, y, theta = map(float, pose)
        add(keys.pose_key(robot), messages.Pose(robot=robot, episode=episode_id, seq=t, stamp=stamp(), x=x, y=y,
                                                theta=theta, measured_seq=t, height=gait.height_of(mode), mode=mode,
                                                source="" if t == 0 else "operator"))
        if t < len(C):
            add(keys.cmd_key(robot), messages.ModeCommand(robot=robot, episode=episode_id, pose_seq=t, seq=t + 1,
                                                          stamp=stamp(), mode=int(C[t]), source="operator"))
    if outcome == "incomplete":
        path = writer.abandon("test")
    else:
        path = writer.finish(event(outcome, 2))
    time.sleep(0.002)  # distinct file names (microsecond stamps) and mtimes
    return read_recording(path).id


def wait_for_port(port: int, timeout: float = 20.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.2):
                return
        except OSError:
            time.sleep(0.05)
    raise TimeoutError(f"nothing listening on 127.0.0.1:{port} after {timeout} s")


#: ``nu`` that makes ``scripted_fit`` kill its worker (no preset's value)
CRASH_NU = 0.75
#: ``nu`` that makes ``scripted_fit`` report progress 1/4 and wait for ``gate_path(demo_paths)`` to exist
GATED_NU = 0.5


def gate_path(demo_paths: list[str]) -> Path:
    return Path(demo_paths[0]).parent / "gate"


def scripted_fit(job_id: str, demos: list[tuple[str, str]], params: dict, progress, parent=None):
    """Worker entry point: dies mid-fit (as a segfault or the OOM killer would) when ``nu == CRASH_NU``; holds
    at progress 1/4 until the gate file appears when ``nu == GATED_NU``; fits normally otherwise."""
    if params["nu"] == CRASH_NU:
        progress[job_id] = (time.time(), 0, 0, "reading demonstrations")
        os._exit(3)
    if params["nu"] == GATED_NU:
        progress[job_id] = (time.time(), 1, 4, "model densities")
        deadline = time.monotonic() + 30
        while not gate_path([path for _, path in demos]).exists() and time.monotonic() < deadline:
            time.sleep(0.02)
    return fit_model_bundle(job_id, demos, params, progress, parent)

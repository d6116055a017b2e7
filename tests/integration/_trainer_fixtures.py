"""Synthetic hexapod demonstrations written as real logger MCAP files, and small process helpers, for the
trainer's tests and its schemathesis bench."""

from __future__ import annotations

import os
import socket
import time
from pathlib import Path

import numpy as np

from services.logger.recorder import DemoRecorder
from services.trainer.jobs import fit_hybrid_model
from services.trainer.store import demo_id
from shared import demos, gait, keys, messages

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
    data_dir: Path, Z: np.ndarray, C: np.ndarray, outcome: str = "goal", robot: str = "hex1", episode: int = 0
) -> str:
    """Record (Z, C) as the logger would: pose, the command issued at it, ..., the final pose; returns the
    demo id. Read back, the demo holds the n pairs (Z[t], C[t]).

    ``outcome="incomplete"`` leaves the file without a clean end (``*.incomplete.mcap``).
    """
    clock = [1.0]

    def stamp() -> float:
        clock[0] += 0.05
        return clock[0]

    def event(kind: str, seq: int) -> messages.Event:
        return messages.Event(robot=robot, seq=seq, stamp=stamp(), kind=kind, detail={"course": "synthetic"})

    reset = event("reset", episode)
    recorder = DemoRecorder(Path(data_dir) / demos.DEMOS_SUBDIR / robot, robot, reset)

    def add(key: str, message) -> None:
        ns = int(message.stamp * 1e9)
        recorder.add(key, type(message).__name__, messages.encode(message), ns, ns, getattr(message, "source", ""))

    add(keys.events_key(robot), reset)
    heights = [gait.height_of(int(mode)) for mode in C]
    for t, pose in enumerate(Z):
        height = heights[min(t, len(C) - 1)]
        add(keys.pose_key(robot), messages.Pose(robot, t, stamp(), *map(float, pose), height))
        if t < len(C):
            add(keys.cmd_key(robot), messages.ModeCommand(robot, t, stamp(), int(C[t]), "teleop"))
    if outcome == "incomplete":
        path = recorder.abandon("test")
    else:
        path = recorder.finish(event(outcome, episode + 1))
    time.sleep(0.002)  # distinct file names (microsecond stamps) and mtimes
    return demo_id(path)


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def wait_for_port(port: int, timeout: float = 20.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.2):
                return
        except OSError:
            time.sleep(0.05)
    raise TimeoutError(f"nothing listening on 127.0.0.1:{port} after {timeout} s")


#: ``nu`` that makes ``scripted_fit`` kill its worker
CRASH_NU = 1.0
#: ``nu`` that makes ``scripted_fit`` report progress 1/4 and wait for ``gate_path(demo_paths)`` to exist
GATED_NU = 0.5


def gate_path(demo_paths: list[str]) -> Path:
    return Path(demo_paths[0]).parent / "gate"


def scripted_fit(job_id: str, demo_paths: list[str], params: dict, progress):
    """Worker entry point: dies mid-fit (as a segfault or the OOM killer would) when ``nu == CRASH_NU``; holds
    at progress 1/4 until the gate file appears when ``nu == GATED_NU``; fits normally otherwise."""
    if params["nu"] == CRASH_NU:
        progress[job_id] = (time.time(), 0, 0)
        os._exit(3)
    if params["nu"] == GATED_NU:
        progress[job_id] = (time.time(), 1, 4)
        deadline = time.monotonic() + 30
        while not gate_path(demo_paths).exists() and time.monotonic() < deadline:
            time.sleep(0.02)
    return fit_hybrid_model(job_id, demo_paths, params, progress)

"""`mimic record` end to end: MCAP files a plain reader opens, right counts and metadata, training sequences."""

import json
import subprocess
import sys

import numpy as np
import pytest
from mcap.reader import make_reader

from services import recordings
from services.recordings import list_recordings
from shared import gait
from shared.models import HybridModel

from ._mcap import recorded_messages
from .conftest import ROBOT, free_port

pytestmark = pytest.mark.slow  # mimic record and ten demonstrations back to back over the services


def run_record(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "services.cli", "record", *args], capture_output=True, text=True,
                          timeout=120)


def test_ten_demos_back_to_back_every_move_is_its_command_and_no_command_crosses_episodes(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    done = run_record("--demos", "10", "--data", str(tmp_path), "--seed", "10", "--endpoint", endpoint, "--json")
    assert done.returncode == 0, done.stderr
    assert "starting router, plant, logger, teleop" in done.stderr and "10/10" in done.stderr
    result = json.loads(done.stdout)
    assert len(result["files"]) == 10 and len(set(result["files"])) == 10
    assert [d["seed"] for d in result["demos"]] == list(range(10, 20))
    assert len({d["episode"] for d in result["demos"]}) == 10

    for path, demo in zip(result["files"], result["demos"]):
        recorded = recorded_messages(path)
        episode = demo["episode"]
        assert {m.episode for kind in recorded.values() for m in kind} == {episode}
        poses = {pose.seq: pose for pose in recorded["Pose"]}
        assert sorted(poses) == list(range(len(poses))) and len(poses) == demo["steps"] + 1
        answers: dict[int, set[int]] = {}
        for command in recorded["ModeCommand"]:
            assert command.source == "operator" and command.pose_seq in poses
            answers.setdefault(command.pose_seq, set()).add(command.mode)
        for seq in range(1, len(poses)):  # each step executed the one command answering the pose before it
            assert answers[seq - 1] == {poses[seq].mode} and poses[seq].source == "operator"
            if demo["outcome"] == "goal":  # and the robot turned the way that mode says (no collision cut it short)
                turned = gait.wrap_angle(poses[seq].theta - poses[seq - 1].theta)
                assert abs(turned - gait.turn_of(poses[seq].mode) * np.radians(15)) < np.radians(8)

    for path, demo in zip(result["files"], result["demos"]):
        assert path.startswith(str(tmp_path)) and path.endswith(".mcap") and ".incomplete" not in path
        with open(path, "rb") as stream:
            reader = make_reader(stream)
            summary = reader.get_summary()
            topics = {channel.id: channel.topic for channel in summary.channels.values()}
            counts = {topics[i]: n for i, n in summary.statistics.channel_message_counts.items()}
            [metadata] = [m.metadata for m in reader.iter_metadata() if m.name == "demo"][-1:]
            assert {s.encoding for s in summary.schemas.values()} == {"jsonschema"}
            assert {c.message_encoding for c in summary.channels.values()} == {"json"}
        foxglove = [recordings.foxglove_topic(ROBOT, name) for name in ("course", "tf", "pose", "body")]
        assert set(counts) == {f"mimic/{ROBOT}/mocap/pose", f"mimic/{ROBOT}/cmd/mode", f"mimic/{ROBOT}/events",
                               *foxglove}
        assert counts[foxglove[0]] == 1  # the course, once
        assert counts[f"mimic/{ROBOT}/events"] == 2  # reset + outcome
        assert counts[f"mimic/{ROBOT}/cmd/mode"] == int(metadata["n_commands"]) >= demo["steps"]
        assert counts[f"mimic/{ROBOT}/mocap/pose"] == int(metadata["n_poses"]) > demo["steps"]
        assert metadata["robot"] == ROBOT and metadata["course"] == "default" and metadata["operator"] == "operator"
        assert metadata["episode"] == demo["episode"] and path.endswith(f"{demo['id']}.mcap")
        assert metadata["seed"] == str(demo["seed"]) and metadata["outcome"] == demo["outcome"]
        assert metadata["complete"] == "true"

    goals = [d for d in result["demos"] if d["outcome"] == "goal"]
    assert len(goals) >= 8  # the expert reaches the goal on this course almost always
    pairs = [(r.demonstration.Z, r.demonstration.C) for r in list_recordings(tmp_path) if r.unusable_reason is None]
    assert len(pairs) == len(goals)
    for (Z, C), demo in zip(pairs, goals):
        assert Z.shape == (demo["steps"], 3) and C.shape == (demo["steps"],)
        assert set(C.tolist()) <= {1, 2, 3, 4, 5, 6}
        assert np.all(np.abs(np.diff(Z[:, :2], axis=0)) < 0.3)  # consecutive poses are one step apart
    model = HybridModel(bandwidth=0.1).fit(pairs)
    assert set(model.modes_.tolist()) == set(np.concatenate([C for _, C in pairs]).tolist())


def test_record_uses_running_services(stack, bus):
    stack.start(["plant", "logger", "teleop"])
    stack.wait_alive(timeout=30)
    done = run_record("--demos", "1", "--endpoint", stack.endpoint, "--json", "--data", "/nonexistent")
    assert done.returncode == 0, done.stderr
    assert "starting" not in done.stderr and "using the running logger" in done.stderr
    [path] = json.loads(done.stdout)["files"]
    assert path.startswith(str(stack.data_dir.resolve()))
    assert [d.path.name for d in list_recordings(stack.data_dir)] == [path.rsplit("/", 1)[1]]

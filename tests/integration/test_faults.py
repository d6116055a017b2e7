"""Faults: kill -9 the logger or the teleop mid-demonstration, restart the router, a logger that cannot write."""

import time

import pytest
import zenoh
from mcap.reader import make_reader

from services.clients.bus import run_episode
from services.clients.trainer import TrainerClient
from services.recordings import DEMOS_SUBDIR, INCOMPLETE_SUFFIX, list_recordings, read_recording
from shared import keys, messages

from .conftest import ROBOT, alive, events, free_port, next_event, reset, stats, wait_for

pytestmark = pytest.mark.slow  # services SIGKILLed and a router restarted in the middle of demonstrations


def test_kill_9_logger_then_teleop_mid_demonstration(stack, bus):
    stack.start(
        ["plant", "logger", "teleop"],
        args={
            # 0.1 s per step; a watchdog of 2 s, not 0.5: on a busy machine the teleop's first answer took longer
            # than 0.5 s, and the recording then held a watchdog event besides the reset
            "plant": ["--realtime-factor", "40", "--watchdog-seconds", "2"],
            "logger": ["--chunk-size", "512", "--flush-seconds", "0.2"],
        },
    )
    stack.wait_alive(timeout=30)
    subscriber = events(bus)
    reset(bus, seed=2)
    wait_for(lambda: stats(bus, "plant")["counters"].get("steps", 0) >= 15, 20, "15 steps")

    stack.children["logger"].kill()
    assert stack.children["logger"].wait(5) == -9
    [path] = (stack.data_dir / DEMOS_SUBDIR / ROBOT).iterdir()
    assert path.name.endswith(INCOMPLETE_SUFFIX)
    demo = read_recording(path)
    assert demo.truncated and not demo.complete and demo.unusable_reason.startswith("incomplete")
    assert demo.metadata["complete"] == "false" and demo.metadata["robot"] == ROBOT
    assert demo.metadata["course"] == "default" and demo.metadata["seed"] == "2"
    assert demo.steps >= 8  # the chunks closed before the kill are all there
    assert demo.counts["Event"] == 1  # the reset, no outcome
    [listed] = list_recordings(stack.data_dir)  # listed, with the reason a training job leaves it out
    assert listed.path == path and listed.unusable_reason.startswith("incomplete")

    stack.children["teleop"].kill()
    watchdog = next_event(subscriber, {"watchdog"}, timeout=5)
    assert watchdog.detail["idle_seconds"] >= 2.0
    held = stats(bus, "plant")
    assert held["watchdog_tripped"] and held["active"] and held["counters"]["watchdog_trips"] == 1
    poses = bus.declare_subscriber(keys.pose_key(ROBOT), zenoh.handlers.FifoChannel(256))
    time.sleep(1.0)
    seen = set()
    while (sample := poses.try_recv()) is not None:
        seen.add(messages.decode(sample.payload.to_bytes(), messages.Pose).seq)
    assert seen == {held["pose_seq"]}  # still published, nothing new: the robot holds still
    later = stats(bus, "plant")
    assert later["counters"]["steps"] == held["counters"]["steps"] and later["counters"]["watchdog_trips"] == 1


def test_router_restart_services_reconnect(stack, bus):
    stack.start(["plant", "logger", "teleop"])
    stack.wait_alive(timeout=30)
    subscriber = events(bus)
    reset(bus, seed=1)
    first = next_event(subscriber, messages.TERMINAL_EVENT_KINDS, timeout=30)

    stack.children["router"].kill()
    stack.children["router"].wait(5)
    wait_for(lambda: stack.children["plant"].poll() is None, 1, "plant still running")
    stack.start(["router"])
    wait_for(lambda: alive(bus) == {"router", "plant", "logger", "teleop"}, 20, "all services back on the router")
    time.sleep(0.5)  # the re-declared subscriptions propagate with the tokens; leave a margin
    reset(bus, seed=1)
    second = next_event(subscriber, messages.TERMINAL_EVENT_KINDS, timeout=30)
    assert second.kind == first.kind and second.detail["steps"] == first.detail["steps"]  # same seed, same run

    recorded = wait_for(lambda: len(found := [r for r in list_recordings(stack.data_dir) if r.complete]) == 2 and found,
                        10, "both demonstrations recorded")
    for demo in recorded:
        with open(demo.path, "rb") as stream:
            assert make_reader(stream).get_summary().statistics.message_count > 2 * first.detail["steps"]
    assert recorded[0].steps == recorded[1].steps


def test_a_logger_that_cannot_write_is_named_by_the_trainer_and_records_again_when_it_can(stack, bus):
    blocker = stack.data_dir / DEMOS_SUBDIR / ROBOT
    blocker.parent.mkdir(parents=True)
    blocker.write_text("a file where the logger's directory should be")  # every write fails (even for root)
    port = free_port()
    stack.start(["plant", "logger", "teleop", "trainer"], args={"trainer": ["--port", str(port)]})
    stack.wait_alive(timeout=60)
    with TrainerClient(f"http://127.0.0.1:{port}") as trainer:
        trainer.wait_healthy()
        assert run_episode(bus, ROBOT, "default", seed=1).outcome.kind == "goal"
        listing = wait_for(lambda: (r := trainer.demos_response())["logger_write_errors"] and r, 10,
                           "the trainer to name the logger's write error")
        assert list(listing["logger_write_errors"]) == [ROBOT] and listing["count"] == 0
        assert "logger" in alive(bus)
        blocker.unlink()
        assert run_episode(bus, ROBOT, "default", seed=2).outcome.kind == "goal"
        wait_for(lambda: (r := trainer.demos_response())["count"] == 1 and not r["logger_write_errors"], 10,
                 "the next demonstration recorded and the error gone")

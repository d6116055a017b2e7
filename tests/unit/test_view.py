"""The live view's state and service without a bus: coalesced updates, bounds, episodes, malformed messages."""

import dataclasses
import json
import logging

import pytest
from fastapi.testclient import TestClient

from services.courses import shipped_course
from services.view.service import LiveView, build_app
from services.view.state import ViewState
from shared import gait
from shared import messages as msg
from shared.robot import PIPE


def pose(robot, seq, x, episode="p-1", height="high", measured=True):
    if not measured:
        return msg.Pose(robot=robot, episode=episode, seq=seq, stamp=float(seq), x=None, y=None, theta=None,
                        measured_seq=None, height=height, mode=gait.HS, source="operator")
    return msg.Pose(robot=robot, episode=episode, seq=seq, stamp=float(seq), x=x, y=0.5, theta=0.0, measured_seq=seq,
                    height=height, mode=gait.HS, source="" if seq == 0 else "operator")


def reset(robot, episode="p-1", course="default"):
    return msg.Event(robot=robot, episode=episode, seq=0, stamp=0.0, kind="reset", detail={"course": course, "seed": 1})


def test_a_new_page_gets_everything_and_then_only_what_changed_once_per_robot():
    state = ViewState(shipped_course)
    robots = [f"hex{i}" for i in range(8)]
    for robot in robots:
        state.on_event(reset(robot))
    version, first = state.changes_since(0)
    assert set(first["robots"]) == set(robots) and list(first["courses"]) == ["default"]
    assert first["modes"]["1"] == "HS" and first["body"]["length"] == gait.GaitParams().robot_length
    for seq in range(1, 101):  # the plant's rate, eight robots, between two updates of the page
        for robot in robots:
            state.on_pose(pose(robot, seq, 0.01 * seq))
            state.on_pose(pose(robot, seq, 0.01 * seq))  # re-published: no new trail point
    version, update = state.changes_since(version)
    assert set(update["robots"]) == set(robots) and update["courses"] == {}
    for robot in robots:
        change = update["robots"][robot]
        assert len(change["trail"]) == 100 and not change["trail_restart"] and change["pose"]["seq"] == 100
    assert state.changes_since(version) == (version, None)


def test_a_new_episode_restarts_the_trail_and_its_outcome_is_listed_once():
    state = ViewState(shipped_course)
    state.on_event(reset("hex1"))
    state.on_pose(pose("hex1", 0, 0.4))
    state.on_pose(pose("hex1", 1, 0.5, height="low"))
    state.on_pose(pose("hex1", 2, 0.6, measured=False))  # no measurement: no trail point
    state.on_event(msg.Event(robot="hex1", episode="p-1", seq=1, stamp=3.0, kind="collision", detail={}))
    version, update = state.changes_since(0)
    assert update["robots"]["hex1"]["trail"] == [[0.4, 0.5, "high"], [0.5, 0.5, "low"]]
    assert update["outcomes"] == [{"robot": "hex1", "episode": "p-1", "kind": "collision", "steps": 2, "stamp": 3.0}]
    state.on_pose(pose("hex1", 0, 0.3, episode="p-2"))  # the next episode, its reset missed
    version, update = state.changes_since(version)
    change = update["robots"]["hex1"]
    assert change["trail_restart"] and change["trail"] == [[0.3, 0.5, "high"]] and change["outcome"] is None
    assert update["outcomes"] == []


def test_beliefs_of_another_episode_are_ignored_and_a_course_file_is_not_read():
    state = ViewState(shipped_course)
    state.on_event(reset("hex1", course="/somewhere/course.toml"))
    belief = msg.Belief(robot="hex1", episode="p-1", pose_seq=0, seq=1, stamp=1.0, mode_probabilities={1: 0.6, 4: 0.4},
                        likeliest_mode=1, mean=(0.4, 0.5, 0.0), spread=(0.1, 0.1, 0.1), model_id="m-1",
                        particles=((0.4, 0.5, 0.0), (0.41, 0.5, 0.1)))
    state.on_belief(belief)
    state.on_belief(msg.Belief(robot="hex1", episode="old-1", pose_seq=0, seq=2, stamp=1.0, mode_probabilities={4: 1.0},
                               likeliest_mode=4, mean=(0, 0, 0), spread=(0, 0, 0), model_id="m-0"))
    _, update = state.changes_since(0)
    shown = update["robots"]["hex1"]["belief"]
    assert shown["probabilities"] == {"1": 0.6, "4": 0.4} and shown["share"] == 0.6 and shown["model_id"] == "m-1"
    assert shown["particles"] == [[0.4, 0.5], [0.41, 0.5]]
    assert update["courses"] == {} and update["robots"]["hex1"]["course"] == ""


def test_robots_beyond_the_limit_are_counted_not_kept():
    state = ViewState(shipped_course, max_robots=2, trail_limit=3)
    for i in range(5):
        state.on_pose(pose(f"hex{i}", 0, 0.4))
    for seq in range(1, 10):
        state.on_pose(pose("hex0", seq, 0.4 + seq))
    assert len(state.robots) == 2 and state.robots_over_limit == 3
    assert [point[0] for point in state.changes_since(0)[1]["robots"]["hex0"]["trail"]] == [7.4, 8.4, 9.4]


def test_malformed_messages_are_counted_and_dropped_and_the_page_streams_updates():
    view = LiveView("default", logging.getLogger("test"))
    view.handle("pose", "mimic/hex1/mocap/pose", b"\xc1garbage")
    view.handle("pose", "mimic/hex2/mocap/pose", msg.encode(pose("hex1", 0, 0.4)))  # robot not the key's
    view.handle("pose", "mimic/hex1/mocap/pose", msg.encode(pose("hex1", 0, 0.4)))
    view.handle_alive("mimic/hex1/alive/plant", True)
    client = TestClient(build_app(view))
    assert "<canvas" in client.get("/").text
    stats = client.get("/stats").json()
    assert stats["rejected_total"] == 2 and stats["received"] == {"pose": 1, "alive": 1}
    with client.stream("GET", "/events") as events:
        line = next(line for line in events.iter_lines() if line.startswith("data: "))
    update = json.loads(line[len("data: "):])
    assert update["robots"]["hex1"]["pose"]["x"] == 0.4 and update["robots"]["hex1"]["services"] == ["plant"]
    assert "default" in update["courses"]


class Clock:
    def __init__(self):
        self.now = 100.0

    def __call__(self):
        return self.now


def test_a_page_learns_how_old_each_robots_pose_and_belief_are():
    clock = Clock()
    state = ViewState(shipped_course, clock=clock)
    state.on_event(reset("hex1"))
    version, update = state.changes_since(0)
    assert update["robots"]["hex1"]["pose_age"] is None and update["full"] and update["stale_seconds"] == 2.0
    state.on_pose(pose("hex1", 0, 0.4))
    clock.now += 1.5
    state.on_pose(pose("hex1", 0, 0.4))  # a re-publication: the plant is there, so the pose is fresh
    state.on_belief(msg.Belief(robot="hex1", episode="p-1", pose_seq=0, seq=0, stamp=1.0, mode_probabilities={1: 1.0},
                               likeliest_mode=1, mean=(0, 0, 0), spread=(0, 0, 0), model_id="m-1"))
    clock.now += 0.25
    version, update = state.changes_since(version)
    assert "full" not in update
    assert update["robots"]["hex1"]["pose_age"] == 0.25 and update["robots"]["hex1"]["belief_age"] == 0.25


def final_pose_then_outcome(state, kind, mode, last_seq, late_final_pose):
    state.on_event(reset("hex1"))
    for seq in range(last_seq + (0 if late_final_pose else 1)):
        state.on_pose(pose("hex1", seq, 0.4 + 0.1 * seq))
    state.on_event(msg.Event(robot="hex1", episode="p-1", seq=1, stamp=9.0, kind=kind,
                             detail={"pose_seq": last_seq, "mode": mode}))
    if late_final_pose:  # poses and events travel on two keys: the final pose may come after the outcome
        state.on_pose(pose("hex1", last_seq, 0.4 + 0.1 * last_seq))


def test_an_outcome_counts_the_steps_its_recording_counts_even_when_the_final_pose_comes_late():
    from shared import demos

    for kind, mode in (("goal", gait.HS), ("help", gait.HELP)):
        state = ViewState(shipped_course)
        final_pose_then_outcome(state, kind, mode, 5, late_final_pose=True)
        poses = [pose("hex1", seq, 0.4 + 0.1 * seq) for seq in range(6)]
        poses[-1] = dataclasses.replace(poses[-1], mode=mode, source="operator")
        [outcome] = state.changes_since(0)[1]["outcomes"]
        assert outcome["steps"] == len(demos.from_poses(poses).C) == (4 if kind == "help" else 5)


def test_a_repeated_outcome_is_listed_once():
    state = ViewState(shipped_course)
    final_pose_then_outcome(state, "goal", gait.HS, 3, late_final_pose=False)
    state.on_event(msg.Event(robot="hex1", episode="p-1", seq=2, stamp=9.5, kind="goal", detail={"pose_seq": 3}))
    assert len(state.changes_since(0)[1]["outcomes"]) == 1


def test_a_reset_after_the_episodes_first_pose_keeps_that_pose():
    state = ViewState(shipped_course)
    state.on_pose(pose("hex1", 0, 0.4))
    state.on_event(reset("hex1"))
    assert state.changes_since(0)[1]["robots"]["hex1"]["trail"] == [[0.4, 0.5, "high"]]


def test_watchdog_takeover_and_help_are_marked_where_the_robot_stood_and_a_new_episode_clears_them():
    state = ViewState(shipped_course)
    state.on_event(reset("hex1"))
    for seq in range(4):
        state.on_pose(pose("hex1", seq, [0.4, 0.5, 0.6, 0.7][seq]))
    version, _ = state.changes_since(0)
    state.on_event(msg.Event(robot="hex1", episode="p-1", seq=1, stamp=5.0, kind="watchdog",
                             detail={"idle_seconds": 3.0, "pose_seq": 1}))
    state.on_event(msg.Event(robot="hex1", episode="p-1", seq=2, stamp=6.0, kind="takeover", detail={"pose_seq": 3}))
    state.on_event(msg.Event(robot="hex1", episode="other-1", seq=3, stamp=6.0, kind="watchdog",
                             detail={"pose_seq": 3}))  # another episode's
    version, update = state.changes_since(version)
    assert update["robots"]["hex1"]["marks"] == [{"kind": "watchdog", "x": 0.5, "y": 0.5, "seq": 1},
                                                 {"kind": "takeover", "x": 0.7, "y": 0.5, "seq": 3}]
    state.on_pose(pose("hex1", 4, 0.8))
    version, update = state.changes_since(version)
    assert "marks" not in update["robots"]["hex1"]  # unchanged: not sent again
    state.on_event(msg.Event(robot="hex1", episode="p-1", seq=4, stamp=7.0, kind="help",
                             detail={"pose_seq": 4, "mode": gait.HELP}))
    assert [mark["kind"] for mark in state.changes_since(version)[1]["robots"]["hex1"]["marks"]] == ["watchdog",
                                                                                                   "takeover", "help"]
    state.on_event(reset("hex1", episode="p-2"))
    assert state.changes_since(0)[1]["robots"]["hex1"]["marks"] == []


def test_the_stream_says_whether_the_bus_is_live():
    view = LiveView("default", logging.getLogger("test"))
    view.handle("pose", "mimic/hex1/mocap/pose", msg.encode(pose("hex1", 0, 0.4)))
    view.bus, view.bus_live = "router on tcp/127.0.0.1:7447 lost, reconnecting…", False
    client = TestClient(build_app(view))
    with client.stream("GET", "/events") as events:
        line = next(line for line in events.iter_lines() if line.startswith("data: "))
    update = json.loads(line[len("data: "):])
    assert update["full"] and update["bus_live"] is False and update["bus"].startswith("router on")
    assert client.get("/stats").json()["bus_live"] is False


def test_a_recording_replays_through_the_views_own_state_one_frame_per_message(tmp_path):
    from test_foxglove_schemas import write_recording

    from services.recordings import read_recording
    from services.view.replay import ReplayError, load_replay, recorded_messages

    path = write_recording(tmp_path, "policy")
    replay = load_replay(path, shipped_course, "default")
    frames = replay["frames"]
    with open(path, "rb") as stream:
        assert len(frames) == len(recorded_messages(stream, path.name))
    assert {frame["robot"] for frame in frames} == {"hex1"}
    assert [frame["t"] for frame in frames] == sorted(frame["t"] for frame in frames)
    assert [frame["trail"] for frame in frames] == sorted(frame["trail"] for frame in frames)
    [outcome] = replay["final"]["outcomes"]
    assert outcome["kind"] == frames[-1]["outcome"] == "goal" and outcome["steps"] == read_recording(path).steps
    assert frames[-1]["trail"] == len(replay["final"]["robots"]["hex1"]["trail"])
    assert frames[0]["outcomes"] == 0 and frames[-1]["outcomes"] == 1
    assert any(frame["belief"] for frame in frames) and "default" in replay["final"]["courses"]

    torn = tmp_path / "torn.mcap"
    torn.write_bytes(path.read_bytes()[: path.stat().st_size * 2 // 3])
    assert 0 < len(load_replay(torn, shipped_course)["frames"]) < len(frames)  # up to the tear
    (tmp_path / "not.mcap").write_bytes(b"hello")
    for bad in (tmp_path / "not.mcap", tmp_path / "missing.mcap"):
        try:
            load_replay(bad, shipped_course)
        except ReplayError as error:
            assert str(bad) in str(error)
        else:
            raise AssertionError(f"{bad} replayed")


def test_only_a_replaying_view_serves_a_recording():
    live = TestClient(build_app(LiveView("default", logging.getLogger("test"))))
    assert live.get("/replay").status_code == 404
    replay = {"file": "x.mcap", "frames": [{"t": 1.0}], "final": {}}
    assert TestClient(build_app(LiveView("default", logging.getLogger("test")), replay=replay)).get(
        "/replay").json() == replay


def test_a_recording_written_before_the_messages_were_declared_once_replays():
    """``mimic view --file`` on a trial of main dbd993c (tests/data/recordings/): its Belief/v4 messages name the
    likeliest mode ``majority``; the page gets it as ``likeliest_mode``."""
    from pathlib import Path

    from services.view.replay import load_replay

    path = Path(__file__).resolve().parents[1] / "data" / "recordings" / "trial.mcap"
    frames = load_replay(path, shipped_course, "default")["frames"]
    beliefs = [frame["belief"] for frame in frames if frame["belief"] is not None]
    assert len(frames) == 60 + 59 + 2 + 59 and beliefs
    for belief in beliefs:
        likeliest = max(belief["probabilities"], key=belief["probabilities"].get)
        assert belief["likeliest_mode"] == int(likeliest) and len(belief["particles"]) == 4
    assert frames[-1]["outcome"] == "goal"


def test_a_recording_posted_to_the_view_replays_as_the_file_would_and_a_bad_one_is_refused(tmp_path):
    from test_foxglove_schemas import write_recording

    from services.view.replay import load_replay

    path = write_recording(tmp_path, "policy")
    client = TestClient(build_app(LiveView("default", logging.getLogger("test"))))
    posted = client.post("/replay", params={"name": "../../trial.mcap"}, content=path.read_bytes())
    assert posted.status_code == 200
    assert posted.json() == {**load_replay(path, shipped_course, "default"), "file": "trial.mcap"}
    refused = client.post("/replay", params={"name": "notes.txt"}, content=b"hello")
    assert refused.status_code == 422 and "notes.txt is not a readable MCAP recording" in refused.json()["detail"]
    assert client.post("/replay", content=b"").status_code == 422
    too_big = client.post("/replay", content=b"\0" * 10, headers={"content-length": str(1 << 40)})
    assert too_big.status_code == 413


def test_a_view_started_mid_episode_draws_the_plants_history_from_the_first_step_once():
    view = LiveView("default", logging.getLogger("test"))
    view.handle_alive("mimic/hex1/alive/policy", True)
    view.handle_alive("mimic/hex1/alive/plant", True)  # a plant's token: the bus thread asks it for its history
    assert view.plants_seen.get_nowait() == "hex1" and view.plants_seen.empty()
    history_key = "mimic/hex1/plant/history"
    # a pose and a watchdog arrived live while the plant's history was on its way: seen once, marked once
    view.handle("pose", "mimic/hex1/mocap/pose", msg.encode(pose("hex1", 3, 0.7)))
    history = [reset("hex1"), *(pose("hex1", seq, 0.4 + 0.1 * seq) for seq in range(4)),
               msg.Event(robot="hex1", episode="p-1", seq=1, stamp=5.0, kind=msg.EventKind.WATCHDOG,
                         detail={"idle_seconds": 1.0, "pose_seq": 2})]
    for message in history:
        view.handle_history(history_key, msg.encoding_of(type(message)), msg.encode(message))
    view.handle("event", "mimic/hex1/events", msg.encode(history[-1]))
    view.handle_history(history_key, "application/json", b"{}")                       # not a history message
    view.handle_history("mimic/hex2/plant/history", msg.encoding_of(msg.Pose), msg.encode(history[1]))  # robot
    _, update = view.changes_since(0)
    robot = update["robots"]["hex1"]
    assert [point[0] for point in robot["trail"]] == pytest.approx([0.4, 0.5, 0.6, 0.7]) and robot["pose"]["seq"] == 3
    assert robot["marks"] == [{"kind": "watchdog", "x": pytest.approx(0.6), "y": 0.5, "seq": 2}]
    assert view.received["history"] == 6 and view.rejects.total == 2


def test_each_robot_shows_the_dimensions_and_modes_its_reset_event_names():
    state = ViewState(shipped_course)
    state.on_event(reset("hex1"))  # an event without a description: the hexapod
    state.on_event(msg.Event(robot="pipe1", episode="q-1", seq=0, stamp=0.0, kind="reset", detail={"course": "pipe"},
                             robot_spec=PIPE.to_dict()))
    _, update = state.changes_since(0)
    assert update["robots"]["hex1"]["robot_spec"] == {
        "name": "hexapod", "dims": ["x", "y", "theta"], "units": ["m", "m", "rad"],
        "modes": {str(code): gait.mode_name(code) for code in gait.WALK_MODES}, "map": True}
    assert update["robots"]["pipe1"]["robot_spec"] == {"name": "pipe", "dims": ["x"], "units": ["m"],
                                                       "modes": {"1": "FAST", "2": "SLOW"}, "map": False}


def gym_reset(robot, episode="g-1"):
    from shared.robot import gym_spec

    spec = gym_spec("CartPole-v1", n_dims=4, n_actions=2, bandwidth=(0.1,) * 4, measurement_std=(0.01,) * 4)
    return spec, msg.Event(robot=robot, episode=episode, seq=0, stamp=0.0, kind="reset",
                           detail={"course": "CartPole-v1"}, robot_spec=spec.to_dict())


def gym_pose(robot, seq, state, episode="g-1", mode=1):
    x, y, theta, whole = gym_reset(robot)[0].pose_fields(state)
    return msg.Pose(robot=robot, episode=episode, seq=seq, stamp=float(seq), x=x, y=y, theta=theta, measured_seq=seq,
                    height="high", mode=mode, source="" if seq == 0 else "policy", state=whole)


def gym_belief(robot, seq, p_a1, episode="g-1"):
    return msg.Belief(robot=robot, episode=episode, pose_seq=seq, seq=seq, stamp=float(seq) + 0.1,
                      mode_probabilities={1: 1 - p_a1, 2: p_a1}, likeliest_mode=1 if p_a1 < 0.5 else 2,
                      mean=(0.0, 0.0, 0.0), spread=(0.1, 0.1, 0.1), model_id="m-1")


def test_a_robot_without_a_map_gets_its_state_dimensions_and_mode_probabilities_by_step():
    state = ViewState(shipped_course, trail_limit=5)
    state.on_event(reset("hex1"))
    state.on_pose(pose("hex1", 0, 0.4))
    spec, event = gym_reset("cart1")
    state.on_event(event)
    states = [(0.01 * seq, -0.02 * seq, 0.03, 0.1 * seq) for seq in range(4)]
    for seq, observation in enumerate(states):
        state.on_pose(gym_pose("cart1", seq, observation))
        state.on_pose(gym_pose("cart1", seq, observation))  # re-published: no second point
        state.on_belief(gym_belief("cart1", seq, 0.2 * seq))
        state.on_command(msg.ModeCommand(robot="cart1", episode="g-1", pose_seq=seq, seq=seq, stamp=float(seq) + 0.2,
                                         mode=2 if seq % 2 else 1, source="policy"))
    version, update = state.changes_since(0)
    assert "series" not in update["robots"]["hex1"] and "state" not in update["robots"]["hex1"]["pose"]
    assert update["robots"]["hex1"]["robot_spec"]["map"] is True
    cart = update["robots"]["cart1"]
    assert cart["robot_spec"] == {"name": "gym:CartPole-v1", "dims": ["o0", "o1", "o2", "o3"], "units": [""] * 4,
                                  "modes": {"1": "a0", "2": "a1"}, "map": False}
    series = cart["series"]
    assert series["restart"] and [seq for seq, _ in series["states"]] == [0, 1, 2, 3]
    assert [value for _, value in series["states"]] == [pytest.approx(list(values)) for values in states]
    assert cart["pose"]["state"] == pytest.approx(list(states[-1]))
    assert [seq for seq, _ in series["beliefs"]] == [0, 1, 2, 3]
    assert [p["2"] for _, p in series["beliefs"]] == pytest.approx([0.0, 0.2, 0.4, 0.6])
    assert series["commands"] == [[0, 1], [1, 2], [2, 1], [3, 2]]

    # later updates send only the new steps; an operator's command for the same step replaces the policy's
    state.on_pose(gym_pose("cart1", 4, (0.5, 0.5, 0.5, 0.5)))
    state.on_command(msg.ModeCommand(robot="cart1", episode="g-1", pose_seq=4, seq=4, stamp=4.2, mode=1,
                                     source="policy"))
    state.on_command(msg.ModeCommand(robot="cart1", episode="g-1", pose_seq=4, seq=0, stamp=4.3, mode=2,
                                     source="operator"))
    version, update = state.changes_since(version)
    series = update["robots"]["cart1"]["series"]
    assert not series["restart"] and series["states"] == [[4, [0.5, 0.5, 0.5, 0.5]]] and series["beliefs"] == []
    assert series["commands"] == [[4, 2]]

    # bounded as the trail is: the latest trail_limit steps
    for seq in range(5, 12):
        state.on_pose(gym_pose("cart1", seq, (0.0, 0.0, 0.0, float(seq))))
    assert [seq for seq, _ in state.changes_since(0)[1]["robots"]["cart1"]["series"]["states"]] == list(range(7, 12))

    # a step the series lacks (the plant's history after live poses) restarts it in order; a new episode clears it
    state.on_pose(gym_pose("cart1", 6, (0.0, 0.0, 0.0, 6.0)))
    version, update = state.changes_since(version)
    assert update["robots"]["cart1"]["series"]["restart"]
    state.on_event(gym_reset("cart1", episode="g-2")[1])
    state.on_pose(gym_pose("cart1", 0, (1.0, 2.0, 3.0, 4.0), episode="g-2"))
    series = state.changes_since(version)[1]["robots"]["cart1"]["series"]
    assert series["restart"] and series["states"] == [[0, [1.0, 2.0, 3.0, 4.0]]] and series["commands"] == []


def test_the_pipe_robots_state_is_its_x_and_a_pose_without_the_named_state_is_left_out():
    state = ViewState(shipped_course)
    state.on_event(msg.Event(robot="pipe1", episode="q-1", seq=0, stamp=0.0, kind="reset", detail={"course": "pipe"},
                             robot_spec=PIPE.to_dict()))
    state.on_pose(pose("pipe1", 0, 0.25, episode="q-1"))
    state.on_pose(pose("pipe1", 1, 0.5, episode="q-1", measured=False))  # no measurement: no point
    _, event = gym_reset("cart1")
    state.on_event(event)
    state.on_pose(pose("cart1", 0, 0.1, episode="g-1"))  # a gym robot's pose without its state
    _, update = state.changes_since(0)
    assert update["robots"]["pipe1"]["series"]["states"] == [[0, [0.25]]]
    assert update["robots"]["cart1"]["series"]["states"] == [] and update["robots"]["cart1"]["pose"]["state"] is None


def test_a_recording_of_a_robot_without_a_map_replays_its_series_step_by_step(tmp_path):
    from services.recordings import EpisodeWriter
    from services.view.replay import load_replay

    spec, event = gym_reset("cart1")
    items = [event]
    for seq in range(4):
        items += [gym_pose("cart1", seq, (0.1 * seq, 0.0, 0.0, 0.0)), gym_belief("cart1", seq, 0.25)]
        items.append(msg.ModeCommand(robot="cart1", episode="g-1", pose_seq=seq, seq=seq, stamp=seq + 0.2, mode=2,
                                     source="policy"))
    items.append(msg.Event(robot="cart1", episode="g-1", seq=1, stamp=9.0, kind="goal", detail={"pose_seq": 3}))
    topics = {"Pose": "mocap/pose", "ModeCommand": "cmd/mode", "Event": "events", "Belief": "policy/belief"}
    writer = EpisodeWriter(tmp_path, "cart1", event)
    for item in items:
        writer.add(f"mimic/cart1/{topics[type(item).__name__]}", item, int(item.stamp * 1e9), int(item.stamp * 1e9))
    replay = load_replay(writer.finish(items[-1]), shipped_course)
    final = replay["final"]["robots"]["cart1"]["series"]
    assert len(final["states"]) == len(final["beliefs"]) == len(final["commands"]) == 4
    counts = [frame["series"]["states"] for frame in replay["frames"]]
    assert counts == sorted(counts) and counts[0] == 0 and counts[-1] == 4

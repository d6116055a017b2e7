"""The live view in a real browser: a plant, its logger and the policy imitating on it over loopback Zenoh, the
view, and headless Chromium driven over the DevTools protocol; the page itself must show the robot moving along
the course, the filter's particles, mode bars summing to one and the episode's outcome, and mark a killed policy
within 2 s. A second test feeds the view's state in-process (no bus) to check, on screenshots and in the DOM, what
the page says when things go wrong: a robot gone quiet, a policy gone, the bus gone, a stream that reconnects
(each outcome still listed once), events marked on the trail, labels of robots side by side that do not overlap.
A robot without a map (CartPole's description) fed the same way must get its panel of per-step plots, live and
replayed."""

from __future__ import annotations

import base64
import io
import itertools
import json
import logging
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from contextlib import contextmanager
from pathlib import Path

import httpx
import jsonschema
import numpy as np
import pytest
import uvicorn
import zenoh
from mcap.reader import make_reader
from PIL import Image
from websockets.sync.client import connect

from services.clients.bus import reset as bus_reset
from services.clients.bus import serve_bundle
from services.courses import load_course
from services.experiment import offline
from services.launcher import Supervisor
from services.recordings import DECODERS, foxglove_topic, list_recordings
from services.view.service import LiveView, build_app
from services.zenoh_util import query_json
from shared import gait, keys, messages

from .conftest import child_serving, free_port, next_event, wait_for

pytestmark = pytest.mark.slow  # the live page in a real browser over trials and a replayed recording

#: the robot the policy drives and the page shows
IMITATOR = "hex2"


def stack_of(stack: Supervisor, robot: str) -> Supervisor:
    """Services for ``robot`` on ``stack``'s router (the policy driving it with the Bayesian filter)."""
    return Supervisor(stack.endpoint, robot, stack.data_dir, echo=False,
                      extra_env={"MIMIC_POLICY": "off", "MIMIC_POLICY_MAP": f"{robot}=bayes"})


def stats_of(bus, robot: str, service: str) -> dict:
    replies = query_json(bus, keys.stats_key(robot, service))
    return replies[0] if replies else {}

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


class DevTools:
    """A minimal DevTools-protocol client for one page target."""

    def __init__(self, url: str):
        self.socket = connect(url, max_size=64 << 20, open_timeout=10, legacy=True)
        self.ids = itertools.count(1)

    def call(self, method: str, **params):
        call_id = next(self.ids)
        self.socket.send(json.dumps({"id": call_id, "method": method, "params": params}))
        while True:
            reply = json.loads(self.socket.recv(timeout=30))
            if reply.get("id") == call_id:
                if "error" in reply:
                    raise RuntimeError(f"{method}: {reply['error']}")
                return reply["result"]

    def evaluate(self, expression: str):
        result = self.call("Runtime.evaluate", expression=expression, returnByValue=True)
        if "exceptionDetails" in result:
            raise RuntimeError(f"{expression}: {result['exceptionDetails']}")
        return result["result"].get("value")


@pytest.fixture
def browser(tmp_path):
    if CHROMIUM is None:
        pytest.skip("no chromium on PATH (Debian: apt-get install -y chromium; .ci/run installs it)")
    port = free_port()
    process = subprocess.Popen(
        [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--no-first-run", "--window-size=1280,800",
         f"--remote-debugging-port={port}", f"--user-data-dir={tmp_path / 'chromium'}", "about:blank"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        def page_target():
            try:
                targets = httpx.get(f"http://127.0.0.1:{port}/json/list", timeout=1).json()
            except httpx.HTTPError:
                return None
            return next((t["webSocketDebuggerUrl"] for t in targets if t.get("type") == "page"), None)

        tools = DevTools(wait_for(page_target, 30, "chromium's DevTools endpoint", interval=0.2))
        yield tools
        tools.socket.close()
    finally:
        process.terminate()
        try:
            process.wait(10)
        except subprocess.TimeoutExpired:
            process.kill()


@pytest.fixture
def view(stack):
    port = free_port()
    env = dict(os.environ, MIMIC_ZENOH_CONNECT=stack.endpoint, PYTHONUNBUFFERED="1")
    process = subprocess.Popen([sys.executable, "-m", "services.view", "--port", str(port)], env=env,
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)

    def up():
        try:
            return httpx.get(f"http://127.0.0.1:{port}/stats", timeout=1).status_code == 200
        except httpx.HTTPError:
            return False

    try:
        wait_for(up, 60, "the view's HTTP port")
        yield f"http://127.0.0.1:{port}"
    finally:
        process.terminate()
        process.wait(10)


@pytest.fixture(scope="module")
def bundle() -> bytes:
    demos = offline.expert_demonstrations(load_course("default"), n=5, seed=0)
    return offline.train(demos.pairs).bundle.to_bytes()


def test_the_page_shows_the_robot_moving_the_particles_the_mode_bars_and_the_outcome(stack, bus, view, browser,
                                                                                      bundle, tmp_path):
    with stack_of(stack, IMITATOR) as imitated, serve_bundle(bus, "m-view", bundle):
        imitated.start(["plant", "logger", "policy"])
        imitated.wait_alive(timeout=60)
        wait_for(lambda: stats_of(bus, IMITATOR, "policy").get("model_id") == "m-view", 30, "the policy's model")
        browser.call("Page.enable")
        browser.call("Page.navigate", url=view + "/")
        status = "(document.getElementById('status') || {}).textContent"
        wait_for(lambda: (browser.evaluate(status) or "").startswith("live on "), 30,
                 "the page to follow the view's event stream and the view the bus")
        outcomes = bus.declare_subscriber(keys.events_key(IMITATOR), zenoh.handlers.FifoChannel(4096))
        start = bus_reset(bus, IMITATOR, "default", seed=3).pose
        trail_length = f"(window.mimicView.robots['{IMITATOR}'] || {{trail: []}}).trail.length"
        wait_for(lambda: browser.evaluate(trail_length) > 10, 60, f"the page to draw ten steps of {IMITATOR}")
        midway = browser.evaluate("JSON.stringify(window.mimicView.drawn)")
        end = next_event(outcomes, messages.TERMINAL_EVENT_KINDS, timeout=120)

        def shown():
            item = browser.evaluate(f"({{...(document.querySelector('#outcomes li[data-episode=\"{end.episode}\"]') "
                                    "|| {dataset: {}}).dataset})")
            return item if item.get("kind") else None

        outcome = wait_for(shown, 10, "the outcome on the page")
        assert {key: outcome[key] for key in ("robot", "kind", "episode")} == {
            "robot": IMITATOR, "kind": end.kind, "episode": end.episode}
        page = json.loads(browser.evaluate("""JSON.stringify({
            drawn: window.mimicView.drawn, trail: window.mimicView.robots.hex2.trail,
            item: {...document.querySelector('#robots li[data-robot="hex2"]').dataset},
            bars: [...document.querySelectorAll('#mode-bars .bar')].map((bar) => Number(bar.dataset.p))})"""))
        screenshot = tmp_path / "view.png"
        screenshot.write_bytes(base64.b64decode(browser.call("Page.captureScreenshot", format="png")["data"]))

    drawn = json.loads(midway)
    assert drawn["course"] == "default" and drawn["robots"] == 1 and drawn["particles"] > 100
    trail = np.array([point[:2] for point in page["trail"]], dtype=float)
    assert np.allclose(trail[0], [start.x, start.y], atol=1e-3)
    assert len(trail) > 20 and np.linalg.norm(trail[-1] - trail[0]) > 1.0  # it walked along the course
    assert {point[2] for point in page["trail"]} == {"high", "low"}  # under the pipe rack it ducked
    assert page["item"]["outcome"] == end.kind
    assert len(page["bars"]) >= 2 and sum(page["bars"]) == pytest.approx(1.0, abs=1e-6)
    assert page["drawn"]["particles"] > 100 and page["drawn"]["trail"] == len(trail) - 1
    assert screenshot.stat().st_size > 10_000
    stats = httpx.get(view + "/stats").json()
    assert stats["rejected_total"] == 0 and stats["received"]["belief"] > 10

    # the logger recorded the episode with the beliefs: every message decodes with its encoding and schema
    recording = wait_for(lambda: [r for r in list_recordings(stack.data_dir, IMITATOR)
                                  if r.metadata.get("episode") == end.episode and r.complete],
                         10, "the episode's file")[0]
    topics = set()
    with open(recording.path, "rb") as stream:
        for schema, channel, message in make_reader(stream).iter_messages():
            json_schema = json.loads(schema.data)
            jsonschema.validators.validator_for(json_schema)(json_schema).validate(json.loads(message.data))
            if schema.name.split("/")[0] in messages.SCHEMAS:
                DECODERS[channel.message_encoding](message.data, messages.SCHEMAS[schema.name.split("/")[0]])
            topics.add(channel.topic)
    assert foxglove_topic(IMITATOR, "particles") in topics and foxglove_topic(IMITATOR, "course") in topics
    assert recording.counts["Belief"] > 10 and recording.model_id == "m-view" and recording.kind == "trial"
    assert int(outcome["steps"]) == recording.steps  # the page counts the steps its recording holds


def test_the_page_marks_a_killed_policy_within_two_seconds(stack, bus, view, browser, bundle):
    with stack_of(stack, IMITATOR) as imitated, serve_bundle(bus, "m-kill", bundle):
        imitated.start(["plant", "policy"], args={"plant": ["--realtime-factor", "4"]})
        imitated.wait_alive(timeout=60)
        wait_for(lambda: stats_of(bus, IMITATOR, "policy").get("model_id") == "m-kill", 30, "the policy's model")
        browser.call("Page.enable")
        browser.call("Page.navigate", url=view + "/")
        selector = json.dumps(f'#robots li[data-robot="{IMITATOR}"]')
        item = f"({{...(document.querySelector({selector}) || {{dataset: {{}}}}).dataset}})"
        bus_reset(bus, IMITATOR, "default", seed=3)
        wait_for(lambda: browser.evaluate(item).get("policy") == "alive" and int(browser.evaluate(item)["seq"]) >= 2,
                 60, "two steps of the policy on the page")
        policy = child_serving(os.getpid(), "policy", IMITATOR)
        assert policy is not None
        os.kill(policy, signal.SIGKILL)
        killed = time.monotonic()
        wait_for(lambda: browser.evaluate(item).get("policy") == "gone", 2, "the killed policy marked on the page")
        marked_after = time.monotonic() - killed
        badge = element_box(browser, f'#robots li[data-robot="{IMITATOR}"] [data-mark="policy-gone"]')
        assert share_of_colour(screenshot(browser), badge, STALE_RED) > 0.4
        assert element_box(browser, '#belief-robot [data-mark="belief-stale"]') is not None
        # the plant is there still: its pose is fresh, the robot not stale
        assert browser.evaluate(item)["stale"] == "false" and "plant" in browser.evaluate(item)["services"]
    print(f"the killed policy was marked gone {marked_after:.2f} s after its kill")
    assert marked_after < 2.0


def screenshot(browser) -> Image.Image:
    return Image.open(io.BytesIO(base64.b64decode(browser.call("Page.captureScreenshot", format="png")["data"])))


def share_of_colour(image: Image.Image, box: dict, colour: tuple[int, int, int], tolerance: int = 30) -> float:
    """The share of the pixels of ``box`` (CSS pixels: x, y, w, h; the screenshot is at device scale 1) that are
    ``colour``."""
    crop = image.convert("RGB").crop((int(box["x"]), int(box["y"]), int(box["x"] + box["w"]), int(box["y"] + box["h"])))
    data = crop.tobytes()
    pixels = [data[i:i + 3] for i in range(0, len(data), 3)]
    return sum(all(abs(a - b) <= tolerance for a, b in zip(pixel, colour)) for pixel in pixels) / max(len(pixels), 1)


def element_box(browser, selector: str) -> dict | None:
    return browser.evaluate(f"(() => {{ const e = document.querySelector({json.dumps(selector)}); if (!e) return null;"
                            " const r = e.getBoundingClientRect();"
                            " return {x: r.x, y: r.y, w: r.width, h: r.height}; })()")


#: the stale badge's and the banner's colours (services/view/index.html)
STALE_RED, BANNER_RED = (0xE0, 0x24, 0x5E), (0xC0, 0x39, 0x2B)
WATCHDOG_ORANGE = (0xFF, 0x9F, 0x1C)


@contextmanager
def serving(view: LiveView, port: int):
    """The view's page on ``port`` until the block ends (its event streams cut, as when the view goes away)."""
    server = uvicorn.Server(uvicorn.Config(build_app(view), host="127.0.0.1", port=port, log_level="warning",
                                           timeout_graceful_shutdown=1))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    wait_for(lambda: server.started, 10, "the page's server")
    try:
        yield
    finally:
        server.should_exit = True
        thread.join(10)


class Plants(threading.Thread):
    """What the plants of ``robots`` send the view: each its pose every 50 ms, a new step every 0.3 s (with a belief
    of its policy for ``hex2``), until its robot is taken out of ``running``."""

    def __init__(self, view: LiveView, robots: dict[str, tuple[float, float]]):
        super().__init__(daemon=True)
        self.view, self.robots, self.running = view, robots, set(robots)
        self.seq = dict.fromkeys(robots, 0)
        self.done = threading.Event()

    def send(self, robot: str) -> None:
        x, y = self.robots[robot]
        seq = self.seq[robot]
        self.view.handle("pose", keys.pose_key(robot), messages.encode(messages.Pose(
            robot=robot, episode=f"{robot}-e1", seq=seq, stamp=float(seq), x=x + 0.01 * seq, y=y, theta=0.0,
            measured_seq=seq, height="high", mode=gait.HS, source="" if seq == 0 else "policy")))

    def run(self) -> None:
        started = time.monotonic()
        while not self.done.wait(0.05):
            for robot in list(self.running):
                seq = int((time.monotonic() - started) / 0.3)
                if seq > self.seq[robot] and robot == "hex2":
                    self.view.handle("belief", keys.belief_key(robot), messages.encode(messages.Belief(
                        robot=robot, episode=f"{robot}-e1", pose_seq=seq, seq=seq, stamp=float(seq),
                        mode_probabilities={gait.HS: 0.7, gait.LS: 0.3}, likeliest_mode=gait.HS, mean=(0.5, 0.5, 0.0),
                        spread=(0.05, 0.05, 0.01), model_id="m-1", particles=((0.5, 0.5, 0.0),))))
                self.seq[robot] = seq
                self.send(robot)


def test_the_page_tells_the_truth_about_quiet_robots_a_gone_policy_and_bus_reconnects_and_marks(browser):
    view = LiveView("default", logging.getLogger("test.view"))
    view.bus, view.bus_live = "live on tcp/127.0.0.1:7447", True
    robots = {"hex1": (0.6, 0.6), "hex2": (0.62, 0.6), "hex3": (0.64, 0.61)}  # side by side: labels would overlap
    for robot in robots:
        view.handle("event", keys.events_key(robot), messages.encode(messages.Event(
            robot=robot, episode=f"{robot}-e1", seq=0, stamp=0.0, kind="reset", detail={"course": "default"})))
        view.handle_alive(keys.alive_key(robot, "plant"), True)
    view.handle_alive(keys.alive_key("hex2", "policy"), True)
    plants = Plants(view, robots)
    plants.start()
    port = free_port()
    try:
        with serving(view, port):
            browser.call("Page.enable")
            browser.call("Page.navigate", url=f"http://127.0.0.1:{port}/")
            items = "document.querySelectorAll('#robots li').length"
            wait_for(lambda: browser.evaluate(items) == 3, 20, "the three robots on the page")
            wait_for(lambda: browser.evaluate("(window.mimicView.robots.hex2.pose || {seq: -1}).seq") >= 3, 10,
                     "three steps of hex2")
            watchdog_seq = plants.seq["hex2"]
            view.handle("event", keys.events_key("hex2"), messages.encode(messages.Event(
                robot="hex2", episode="hex2-e1", seq=1, stamp=9.0, kind="watchdog",
                detail={"idle_seconds": 3.0, "pose_seq": watchdog_seq})))
            goal_seq = plants.seq["hex3"]
            view.handle("event", keys.events_key("hex3"), messages.encode(messages.Event(
                robot="hex3", episode="hex3-e1", seq=1, stamp=9.0, kind="goal",
                detail={"pose_seq": goal_seq, "mode": gait.HS})))
            outcomes = "[...document.querySelectorAll('#outcomes li')].map((li) => ({...li.dataset}))"
            wait_for(lambda: browser.evaluate(outcomes), 10, "the outcome on the page")
            drawn = wait_for(lambda: (d := browser.evaluate("window.mimicView.drawn")) and d["marks"] and d, 10,
                             "the watchdog mark")
            image = screenshot(browser)
            assert browser.evaluate(outcomes) == [{"robot": "hex3", "kind": "goal", "episode": "hex3-e1",
                                                   "steps": str(goal_seq)}]
            [mark] = drawn["marks"]
            assert mark["robot"] == "hex2" and mark["kind"] == "watchdog"
            ring = {"x": mark["x"] - 1, "y": mark["y"] + 5, "w": 3, "h": 2}  # inside the disc, below its letter
            assert share_of_colour(image, ring, WATCHDOG_ORANGE) > 0.8
            labels = drawn["labels"]
            assert {label["robot"] for label in labels} == set(robots)
            for a, b in itertools.combinations(labels, 2):  # no two labels share a pixel
                assert (a["x"] + a["w"] <= b["x"] or b["x"] + b["w"] <= a["x"] or a["y"] + a["h"] <= b["y"]
                        or b["y"] + b["h"] <= a["y"]), (a, b)
            ages = browser.evaluate("[...document.querySelectorAll('#robots li .age')].map((e) => e.textContent)")
            assert all(age.startswith("last pose ") and age.endswith(" s ago") for age in ages), ages
            services = browser.evaluate("document.querySelector('#robots li[data-robot=\"hex2\"]').dataset.services")
            assert services == "plant policy"

        # the view went away and came back: the page's stream reconnects and gets everything again, once
        status = "document.getElementById('status').textContent"
        wait_for(lambda: "not answering" in browser.evaluate(status), 10, "the page to see the view gone")
        assert share_of_colour(screenshot(browser), element_box(browser, "#banner"), BANNER_RED) > 0.5
        with serving(view, port):
            wait_for(lambda: browser.evaluate(status).startswith("live on"), 20, "the stream to reconnect")
            time.sleep(0.5)
            assert len(browser.evaluate(outcomes)) == 1
            assert not browser.evaluate("document.getElementById('banner').classList.contains('shown')")

            # hex2's policy is killed (its token goes) and its plant falls silent: marked within 2 s
            plants.running.discard("hex2")
            view.handle_alive(keys.alive_key("hex2", "policy"), False)
            gone_at = time.monotonic()
            hex2 = "({...document.querySelector('#robots li[data-robot=\"hex2\"]').dataset})"
            wait_for(lambda: browser.evaluate(hex2)["policy"] == "gone", 2, "the policy marked gone")
            wait_for(lambda: browser.evaluate(hex2)["stale"] == "true", 3, "hex2 marked stale")
            stale_after = time.monotonic() - gone_at
            assert browser.evaluate("document.querySelector('#robots li[data-robot=\"hex1\"]').dataset.stale") == \
                "false"
            badge = element_box(browser, '#robots li[data-robot="hex2"] [data-mark="stale"]')
            assert share_of_colour(screenshot(browser), badge, STALE_RED) > 0.4
            assert element_box(browser, '#belief-robot [data-mark="belief-stale"]') is not None

            # the router is gone: a banner over the course says so
            view.bus, view.bus_live = "router on tcp/127.0.0.1:7447 lost, reconnecting…", False
            wait_for(lambda: browser.evaluate("document.getElementById('banner').textContent").startswith(
                "The bus is gone"), 5, "the banner")
            assert share_of_colour(screenshot(browser), element_box(browser, "#banner"), BANNER_RED) > 0.5
    finally:
        plants.done.set()
    print(f"the quiet robot was marked stale {stale_after:.2f} s after its last pose")
    assert 1.9 <= stale_after <= 2.5  # stale 2 s after the last pose (50 ms before), drawn every 250 ms


def test_mimic_view_file_replays_a_recording_with_play_pause_and_scrub(browser, tmp_path):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "unit"))
    from test_foxglove_schemas import write_recording  # the recording the schema tests build, a policy's trial

    recording = write_recording(tmp_path, "policy")
    port = free_port()
    player = subprocess.Popen([sys.executable, "-m", "services.cli", "view", "--file", str(recording), "--port",
                               str(port)], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        def up():
            try:
                return httpx.get(f"http://127.0.0.1:{port}/replay", timeout=1).status_code == 200
            except httpx.HTTPError:
                return False

        wait_for(up, 30, "the player's page", interval=0.2)
        browser.call("Page.enable")
        browser.call("Page.navigate", url=f"http://127.0.0.1:{port}/")
        frames = wait_for(lambda: browser.evaluate("(window.mimicView || {}).replay && window.mimicView.replay.frames"), 20,
                          "the recording on the page")
        seq = "Number(document.querySelector('#robots li[data-robot=\"hex1\"]').dataset.seq)"
        outcomes = "document.querySelectorAll('#outcomes li').length"
        assert browser.evaluate(seq) == -1 and browser.evaluate(outcomes) == 0  # the first frame: the reset
        assert browser.evaluate("document.getElementById('banner').classList.contains('shown')") is False

        def scrub_to(index):
            browser.evaluate(f"(() => {{ const s = document.getElementById('scrub'); s.value = {index};"
                             " s.dispatchEvent(new Event('input')); })()")
            time.sleep(0.3)

        scrub_to(frames - 1)  # the end: every step, the outcome once, the plots drawn
        assert browser.evaluate(seq) == 6 and browser.evaluate(outcomes) == 1
        end = json.loads(browser.evaluate("JSON.stringify(window.mimicView.drawn)"))
        assert end["trail"] > 3 and end["plot"]["beliefs"] == 6
        plot = element_box(browser, "#plots")
        assert abs(end["plot"]["cursor"] - plot["w"]) < 2  # the cursor at the end of the plots
        scrub_to(frames // 2)
        middle = browser.evaluate(seq)
        assert 0 < middle < 6 and browser.evaluate(outcomes) == 0
        assert json.loads(browser.evaluate("JSON.stringify(window.mimicView.drawn)"))["trail"] < end["trail"]

        browser.evaluate("document.getElementById('play').click()")  # play: the steps move on at the file's pace
        assert browser.evaluate("document.getElementById('play').dataset.state") == "playing"
        wait_for(lambda: browser.evaluate(seq) > middle, 5, "the replay to move on")
        browser.evaluate("document.getElementById('play').click()")  # pause: they stop
        paused = browser.evaluate("Number(document.getElementById('scrub').value)")
        time.sleep(1.5)
        assert browser.evaluate("Number(document.getElementById('scrub').value)") == paused
        assert browser.evaluate("document.getElementById('play').dataset.state") == "paused"
    finally:
        player.terminate()
        player.wait(10)


def _drop(browser, name: str, data: bytes) -> None:
    """Drop a file holding ``data`` on the page, as a user dragging it from the desktop does (a File in the drop
    event's DataTransfer)."""
    browser.evaluate(f"""(() => {{
        const bytes = Uint8Array.from(atob({json.dumps(base64.b64encode(data).decode())}), (c) => c.charCodeAt(0));
        const transfer = new DataTransfer();
        transfer.items.add(new File([bytes], {json.dumps(name)}));
        document.getElementById("stage").dispatchEvent(new DragEvent("drop", {{ dataTransfer: transfer, bubbles: true,
                                                                              cancelable: true }}));
    }})()""")


def test_a_recording_dropped_on_the_live_page_replays_there_with_a_working_scrubber(browser, tmp_path):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "unit"))
    from test_foxglove_schemas import write_recording  # the recording the schema tests build, a policy's trial

    recording = write_recording(tmp_path, "policy")
    view = LiveView("default", logging.getLogger("test.view"))
    view.bus, view.bus_live = "live on tcp/127.0.0.1:7447", True
    view.handle("event", keys.events_key("hex9"), messages.encode(messages.Event(
        robot="hex9", episode="hex9-e1", seq=0, stamp=0.0, kind="reset",
        detail={"course": "default"})))
    port = free_port()
    status = "(document.getElementById('status') || {}).textContent || ''"
    with serving(view, port):
        browser.call("Page.enable")
        browser.call("Page.navigate", url=f"http://127.0.0.1:{port}/")
        wait_for(lambda: browser.evaluate(status).startswith("live on"), 20, "the live page")
        _drop(browser, "notes.txt", b"hello")  # not a recording: said so, the page stays live
        wait_for(lambda: "cannot replay" in browser.evaluate(status), 10, "the refusal")
        assert "notes.txt is not a readable MCAP recording" in browser.evaluate(status)
        assert browser.evaluate("window.mimicView.replay") is None
        _drop(browser, recording.name, recording.read_bytes())
        frames = wait_for(lambda: browser.evaluate("(window.mimicView.replay || {}).frames"), 20,
                          "the dropped recording on the page")
        assert browser.evaluate(status).startswith(f"replaying {recording.name} ({frames} messages)")
        robots = "[...document.querySelectorAll('#robots li')].map((li) => li.dataset.robot)"
        assert browser.evaluate(robots) == ["hex1"]  # the recording's robot, not the live bus's any more
        seq = "Number(document.querySelector('#robots li[data-robot=\"hex1\"]').dataset.seq)"
        outcomes = "document.querySelectorAll('#outcomes li').length"
        assert browser.evaluate(seq) == -1 and browser.evaluate(outcomes) == 0  # the first frame: the reset
        browser.evaluate(f"(() => {{ const s = document.getElementById('scrub'); s.value = {frames - 1};"
                         " s.dispatchEvent(new Event('input')); })()")
        wait_for(lambda: browser.evaluate(seq) == 6, 5, "the last frame")
        assert browser.evaluate(outcomes) == 1
        # the live stream is closed: a robot new on the bus does not come back onto the page
        view.handle("event", keys.events_key("hex8"), messages.encode(messages.Event(
            robot="hex8", episode="hex8-e1", seq=0, stamp=0.0, kind="reset",
            detail={"course": "default"})))
        time.sleep(1.0)
        assert browser.evaluate(robots) == ["hex1"]


def test_the_page_plots_a_robot_without_a_map_by_step_beside_the_hexapods_map(browser, tmp_path):
    """A Gymnasium robot (CartPole's description, its poses carrying the whole observation) fed to the view: a panel
    with one plot per observation entry, the belief's two mode probabilities and the commanded mode instead of the
    course; a hexapod joining brings the course back, drawn as before, with the panel beside it."""
    from shared.robot import gym_spec

    spec = gym_spec("CartPole-v1", n_dims=4, n_actions=2, bandwidth=(0.1,) * 4, measurement_std=(0.01,) * 4)
    view = LiveView("default", logging.getLogger("test.view"))
    view.bus, view.bus_live = "live on tcp/127.0.0.1:7447", True
    steps = 12
    recorded, item_keys = [], {"Pose": keys.pose_key("cart1"), "Event": keys.events_key("cart1"),
                               "Belief": keys.belief_key("cart1"), "ModeCommand": keys.cmd_key("cart1")}

    def send(tag: str, message) -> None:
        view.handle(tag, item_keys[type(message).__name__], messages.encode(message))
        recorded.append(message)

    send("event", messages.Event(robot="cart1", episode="cart1-e1", seq=0, stamp=0.0, kind="reset",
                                 detail={"course": "CartPole-v1"}, robot_spec=spec.to_dict()))
    for seq in range(steps):
        observation = (0.01 * seq, 0.1 * np.sin(seq), 0.02 * seq, -0.1 * seq)
        x, y, theta, state = spec.pose_fields(observation)
        send("pose", messages.Pose(
            robot="cart1", episode="cart1-e1", seq=seq, stamp=float(seq), x=x, y=y, theta=theta, measured_seq=seq,
            height="high", mode=1 + seq % 2, source="" if seq == 0 else "policy", state=state))
        p = 0.5 + 0.4 * np.sin(seq / 2)
        send("belief", messages.Belief(
            robot="cart1", episode="cart1-e1", pose_seq=seq, seq=seq, stamp=seq + 0.1,
            mode_probabilities={1: float(1 - p), 2: float(p)}, likeliest_mode=1 if p < 0.5 else 2,
            mean=(x, y, theta), spread=(0.01, 0.01, 0.01), model_id="m-1"))
        send("cmd", messages.ModeCommand(
            robot="cart1", episode="cart1-e1", pose_seq=seq, seq=seq, stamp=seq + 0.2, mode=1 if p < 0.5 else 2,
            source="policy"))
    recorded.append(messages.Event(robot="cart1", episode="cart1-e1", seq=1, stamp=steps + 0.5, kind="timeout",
                                   detail={"pose_seq": steps - 1}))
    port = free_port()
    drawn = "JSON.stringify(window.mimicView.drawn)"
    with serving(view, port):
        browser.call("Page.enable")
        browser.call("Page.navigate", url=f"http://127.0.0.1:{port}/")
        panel = '#panels .panel[data-robot="cart1"]'
        wait_for(lambda: browser.evaluate(f"document.querySelectorAll('{panel} canvas[data-plot=state]').length")
                 == 4, 20, "cart1's panel")
        wait_for(lambda: json.loads(browser.evaluate(drawn)).get("series", {}).get("cart1", {}).get("commands")
                 == steps, 10, "cart1's steps plotted")
        assert browser.evaluate("document.body.classList.contains('mapless')")  # no course to draw it on
        plots = browser.evaluate(f"[...document.querySelectorAll('{panel} canvas')].map((c) => ({{...c.dataset}}))")
        assert [(plot["plot"], plot.get("dim")) for plot in plots] == [
            ("state", "o0"), ("state", "o1"), ("state", "o2"), ("state", "o3"), ("modes", None), ("commands", None)]
        assert all(plot["points"] == str(steps) and plot["lines"] == "1" for plot in plots if plot["plot"] != "modes")
        [modes] = [plot for plot in plots if plot["plot"] == "modes"]
        assert modes["lines"] == "2" and modes["points"] == str(2 * steps)
        series = json.loads(browser.evaluate(drawn))["series"]["cart1"]
        assert series == {"dims": dict.fromkeys(["o0", "o1", "o2", "o3"], steps), "modes": {"a0": steps, "a1": steps},
                          "commands": steps}
        caption = f"document.querySelector('{panel} figure.wide figcaption').textContent"
        assert browser.evaluate(caption) == "mode probabilitiesa0a1"  # the description's mode names in the legend
        heading = browser.evaluate(f"document.querySelector('{panel} h3').textContent")
        assert heading.startswith(f"cart1 · gym:CartPole-v1 · step {steps - 1} · cmd a")
        item = browser.evaluate("document.querySelector('#robots li[data-robot=\"cart1\"]').textContent")
        assert "state (0.11, " in item and "HS" not in item
        box = element_box(browser, f"{panel} canvas[data-dim=o1]")
        image = screenshot(browser)
        assert share_of_colour(image, box, (0x4E, 0x8C, 0xFF), tolerance=60) > 0.005  # the line is drawn
        image.save(tmp_path / "mapless.png")

        # a hexapod on the default course joins: its map is drawn as before, the panel beside it
        view.handle("event", keys.events_key("hex1"), messages.encode(messages.Event(
            robot="hex1", episode="hex1-e1", seq=0, stamp=0.0, kind="reset", detail={"course": "default"})))
        view.handle("pose", keys.pose_key("hex1"), messages.encode(messages.Pose(
            robot="hex1", episode="hex1-e1", seq=0, stamp=0.0, x=0.6, y=0.6, theta=0.0, measured_seq=0,
            height="high", mode=gait.HS, source="")))
        wait_for(lambda: json.loads(browser.evaluate(drawn))["robots"] == 1, 10, "the hexapod on the map")
        assert json.loads(browser.evaluate(drawn))["course"] == "default"
        assert not browser.evaluate("document.body.classList.contains('mapless')")
        assert browser.evaluate("document.body.classList.contains('with-panels')")
        assert browser.evaluate("document.querySelectorAll('#panels .panel').length") == 1

        # a recording of the same episode dropped on the page: the player shows the panel up to the frame it is at
        from services.recordings import EpisodeWriter

        writer = EpisodeWriter(tmp_path / "recording", "cart1", recorded[0])
        for item in recorded:
            stamp_ns = int(item.stamp * 1e9)
            writer.add(item_keys[type(item).__name__], item, stamp_ns, stamp_ns)
        recording = writer.finish(recorded[-1])
        _drop(browser, recording.name, recording.read_bytes())
        frames = wait_for(lambda: browser.evaluate("(window.mimicView.replay || {}).frames"), 20,
                          "the dropped recording on the page")
        plotted = "Number(document.querySelector('#panels canvas[data-dim=o0]').dataset.points)"
        wait_for(lambda: browser.evaluate("document.body.classList.contains('mapless')"), 5, "the player's panel")
        for index, expected in ((frames - 1, steps), (frames // 2, steps // 2)):
            browser.evaluate(f"(() => {{ const s = document.getElementById('scrub'); s.value = {index};"
                             " s.dispatchEvent(new Event('input')); })()")
            wait_for(lambda: abs(browser.evaluate(plotted) - expected) <= 1, 5, f"the panel at frame {index}")

"""The live view in a real browser: a plant, its logger and the policy imitating on it over loopback Zenoh, the
view, and headless Chromium driven over the DevTools protocol; the page itself must show the robot moving along
the course, the filter's particles, mode bars summing to one and the episode's outcome."""

from __future__ import annotations

import base64
import itertools
import json
import os
import shutil
import subprocess
import sys

import httpx
import jsonschema
import numpy as np
import pytest
import zenoh
from mcap.reader import make_reader
from websockets.sync.client import connect

from services.clients.bus import reset as bus_reset
from services.clients.bus import serve_bundle
from services.courses import load_course
from services.experiment import offline
from services.launcher import Supervisor
from services.recordings import DECODERS, foxglove_topic, list_recordings
from services.zenoh_util import query_json
from shared import keys, messages

from .conftest import free_port, next_event, wait_for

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
        assert outcome == {"robot": IMITATOR, "kind": end.kind, "episode": end.episode}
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

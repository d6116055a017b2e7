"""The shipped Foxglove layout (deploy/foxglove/layout.json, Foxglove's layout export format: ``configById``,
``layout``, ``userNodes``) names only what a trial recording holds: every topic a panel shows is one of its
channels, every Plot series a numeric field of that channel's JSON Schema, one series per mode code of
shared/gait.py against the policy's help threshold, and each panel's settings are ones Foxglove's own layout types
(the foxglove-sdk's ``foxglove.layouts``) know."""

from __future__ import annotations

import json
import re
from pathlib import Path

import foxglove.layouts as fl
import pytest
from test_foxglove_schemas import ROBOT, channels, write_recording

from services import foxglove
from shared.policy import BayesConfig
from shared import gait, keys

LAYOUT = Path(__file__).resolve().parents[2] / "deploy" / "foxglove" / "layout.json"
#: panel type (before the ``!`` of its id) -> the foxglove-sdk's config type for it
CONFIG_TYPES = {"3D": fl.ThreeDeeConfig, "Plot": fl.PlotConfig, "RawMessages": fl.RawMessagesConfig}


@pytest.fixture(scope="module")
def layout() -> dict:
    return json.loads(LAYOUT.read_text())


@pytest.fixture(scope="module")
def trial(tmp_path_factory) -> dict[str, tuple[str, dict, list[dict]]]:
    return channels(write_recording(tmp_path_factory.mktemp("trial"), "policy"))


def panels(layout: dict, kind: str) -> dict[str, dict]:
    return {panel_id: config for panel_id, config in layout["configById"].items() if panel_id.split("!")[0] == kind}


def scripts(layout: dict) -> dict[str, tuple[list[str], str, str]]:
    """output topic -> (input topics, source code, name) of each user script in the layout."""
    found = {}
    for node in layout["userNodes"].values():
        source = node["sourceCode"]
        inputs = json.loads(re.search(r"export const inputs = (\[.*?\]);", source).group(1))
        output = json.loads(re.search(r"export const output = (\".*?\");", source).group(1))
        found[output] = (inputs, source, node["name"])
    return found


def field_type(schema: dict, path: list[str]) -> str:
    """The JSON-Schema type at ``path`` (field names) in ``schema``; KeyError when a field is not there."""
    for name in path:
        schema = schema["properties"][name]
    return schema["type"]


def split_path(path: str) -> tuple[str, list[str]]:
    """``mimic/hex1/cmd/mode.mode`` -> (``mimic/hex1/cmd/mode``, [``mode``]): topics hold no dots."""
    topic, *fields = path.split(".")
    return topic, fields


def panel_ids(tree) -> set[str]:
    return {tree} if isinstance(tree, str) else panel_ids(tree["first"]) | panel_ids(tree["second"])


def test_every_panel_is_placed_and_knows_only_foxglove_settings(layout):
    assert panel_ids(layout["layout"]) == set(layout["configById"])
    for panel_id, config in layout["configById"].items():
        known = set(CONFIG_TYPES[panel_id.split("!")[0]]()._to_dict()) | {"title"}
        assert set(config) <= known, (panel_id, set(config) - known)
        for series in config.get("paths", []):
            assert set(series) <= set(fl.PlotSeries(value="")._to_dict()), series


def test_the_3d_panel_shows_the_robots_views_in_the_world_following_the_robot(layout, trial):
    [config] = panels(layout, "3D").values()
    assert config["fixedFrame"] == foxglove.WORLD_FRAME and config["followTf"] == foxglove.robot_frame(ROBOT)
    assert set(config["topics"]) == {foxglove.topic(ROBOT, name) for name in ("course", "tf", "body", "particles",
                                                                               "pose")}
    assert set(config["topics"]) <= set(trial)


def test_every_plot_series_is_a_numeric_field_of_a_recorded_channel_or_of_a_script(layout, trial):
    outputs = scripts(layout)
    for config in panels(layout, "Plot").values():
        for series in config["paths"]:
            topic, fields = split_path(series["value"])
            if topic in outputs:
                assert re.search(rf"return {{ {fields[0]}: [0-9.]+ }};", outputs[topic][1]), series
                continue
            assert topic in trial, series
            assert field_type(trial[topic][1], fields) in ("number", "integer"), series
    for inputs, _, _ in outputs.values():
        assert set(inputs) <= set(trial)


def test_the_mode_plot_has_every_mode_code_against_the_policys_help_threshold(layout):
    [modes] = [config for config in panels(layout, "Plot").values()
               if any(".mode_probabilities." in series["value"] for series in config["paths"])]
    belief = keys.belief_key(ROBOT)
    probabilities = [series["value"] for series in modes["paths"] if series["value"].startswith(belief)]
    assert probabilities == [f"{belief}.mode_probabilities.{code}" for code in sorted(gait.MODE_NAMES)]
    [(threshold_topic, (_, source, _))] = scripts(layout).items()
    assert f"{threshold_topic}.threshold" in [series["value"] for series in modes["paths"]]
    threshold = float(re.search(r"return { threshold: ([0-9.]+) };", source).group(1))
    assert threshold == BayesConfig().filter.help_threshold


def test_commanded_against_executed_mode_and_raw_messages_of_the_belief_and_events(layout, trial):
    values = {series["value"] for config in panels(layout, "Plot").values() for series in config["paths"]}
    assert {f"{keys.cmd_key(ROBOT)}.mode", f"{keys.pose_key(ROBOT)}.mode"} <= values
    raw = {config["topicPath"] for config in panels(layout, "RawMessages").values()}
    assert raw == {keys.belief_key(ROBOT), keys.events_key(ROBOT)} and raw <= set(trial)

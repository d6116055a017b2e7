"""The robot description (shared/robot.py): the two shipped robots, its round trip and what it refuses."""

import json
import math

import msgpack
import pytest

from shared import gait, pipe, training
from shared.policy import BayesConfig
from shared.robot import HEXAPOD, PIPE, SHIPPED, RobotMode, RobotSpec, StateDim, spec_named


def test_the_hexapod_description_is_the_gait_module_and_the_hexapod_preset():
    assert HEXAPOD.n_dims == 3 and HEXAPOD.dim_names == ("x", "y", "theta")
    assert HEXAPOD.mode_codes == gait.WALK_MODES and HEXAPOD.initial_mode == gait.HS
    assert HEXAPOD.help_code == gait.HELP and HEXAPOD.step_guard
    assert [HEXAPOD.mode_name(code) for code in (*gait.WALK_MODES, gait.HELP)] == \
        [gait.mode_name(code) for code in (*gait.WALK_MODES, gait.HELP)]
    hexapod = training.preset_params(training.HEXAPOD)
    assert hexapod["bandwidth"] == list(HEXAPOD.bandwidth) and hexapod["initial_mode"] == HEXAPOD.initial_mode
    assert training.resolve_params()["periodic"] == training.resolve_params({"periodic": [
        {"dim": dim, "low": low, "high": high} for dim, (low, high) in HEXAPOD.periodic.items()]})["periodic"]
    assert HEXAPOD.periodic == {2: (-math.pi, math.pi)}
    assert BayesConfig().measurement_std == HEXAPOD.measurement_std


def test_the_pipe_description_is_the_pipe_robot():
    assert PIPE.n_dims == 1 and PIPE.mode_codes == (pipe.FAST, pipe.SLOW) and PIPE.initial_mode == pipe.FAST
    assert PIPE.periodic == {} and not PIPE.step_guard
    assert PIPE.bandwidth == (pipe.preset_setup(pipe.DEFAULT).training["bandwidth"],)
    assert spec_named("pipe") is PIPE and set(SHIPPED) == {"hexapod", "pipe"}
    with pytest.raises(ValueError, match=r"unknown robot 'crab'; expected one of \['hexapod', 'pipe'\]"):
        spec_named("crab")


@pytest.mark.parametrize("spec", [HEXAPOD, PIPE])
def test_a_description_round_trips_through_msgpack_and_json(spec):
    data = spec.to_dict()
    assert RobotSpec.from_dict(msgpack.unpackb(msgpack.packb(data), raw=False)) == spec
    assert RobotSpec.from_dict(json.loads(json.dumps(data))) == spec
    floats = {**data, "modes": [{**m, "code": float(m["code"])} for m in data["modes"]],
              "initial_mode": float(data["initial_mode"])}
    assert RobotSpec.from_dict(floats) == spec  # integral floats, as a plain-map check leaves numbers


def _edited(**changes):
    return {**HEXAPOD.to_dict(), **changes}


@pytest.mark.parametrize("data, message", [
    ([], "a robot description is a map"),
    ({k: v for k, v in HEXAPOD.to_dict().items() if k != "modes"}, r"missing \['modes'\]"),
    (_edited(extra=1), r"unexpected \['extra'\]"),
    (_edited(version=2), "unsupported robot description version 2"),
    (_edited(dims=[]), "dims must be a tuple of 1 to 64"),
    (_edited(dims=[{"name": "x"}]), "dims must be a list of"),
    (_edited(dims=[{"name": "x", "unit": "m", "period": [1.0, 0.0]}] * 3), "period must be None or finite"),
    (_edited(dims=[{"name": "x", "unit": "m", "period": None}] * 3), "state dimension names repeat"),
    (_edited(modes=[{"code": 1, "name": "A"}, {"code": 1, "name": "B"}]), "mode codes and names must be distinct"),
    (_edited(modes=[{"code": 1.5, "name": "A"}]), "a mode code must be an integer, got 1.5"),
    (_edited(modes=[{"code": True, "name": "A"}]), "a mode code must be an integer, got True"),
    (_edited(modes=[{"code": -1, "name": "STOP"}]), "the help code -1 is one of its modes"),
    (_edited(initial_mode=9), r"initial mode 9 is none of its modes \[1, 2, 3, 4, 5, 6\]"),
    (_edited(bandwidth=[0.04, 0.04]), "bandwidth must be 3 positive numbers"),
    (_edited(measurement_std=[0.01, 0.0, 0.02]), "measurement_std must be positive finite numbers"),
    (_edited(bandwidth=[0.04, float("nan"), 0.07]), "bandwidth must be positive finite numbers"),
    (_edited(step_guard="yes"), "step_guard must be true or false"),
    (_edited(name="x" * 65), "the robot's name must be printable text of 1 to 64"),
])
def test_a_malformed_description_is_refused_naming_the_field(data, message):
    with pytest.raises(ValueError, match=message):
        RobotSpec.from_dict(data)


def test_a_description_built_in_code_is_checked_too():
    with pytest.raises(ValueError, match="dims must be a tuple"):
        RobotSpec("r", [StateDim("x")], (RobotMode(1, "A"),), 1, (0.1,), (0.1,))
    with pytest.raises(ValueError, match="has no mode 7"):
        PIPE.mode_name(7)
    assert PIPE.mode_name(-1) == "HELP"
    assert PIPE.describe() == "pipe: state (x m), modes FAST=1, SLOW=2"

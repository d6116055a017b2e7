"""The plant's sensing and actuation faults (PlantConditions): validation, occlusion, dropout, latency, noise and
slip scales, and that the default conditions leave every seeded run as it was."""

import copy
import math
import tomllib
from importlib import resources

import numpy as np
import pytest

from services.courses import load_course
from services.plant.sim import HexapodSim, PlantConditions, rollout
from shared import gait
from shared.course import Course, points_in_polygon
from shared.gait import GaitParams

NO_SLIP = GaitParams(slip_distance_std=0.0, slip_heading_std=0.0, slip_lateral_std=0.0)
CORRIDOR_A = (0.4, 0.475, 0.0)  # facing the pipe rack (overhead, x from 1.0 to 1.5), the wall at x = 2.6 behind it
#: a pose in corridor B from which left turns circle in place, clear of every wall, as long as there is no slip
CIRCLING = (2.278, 1.2, math.pi / 2)


@pytest.fixture(scope="module")
def course():
    return load_course("default")


def run(sim, modes, start=CORRIDOR_A, seed=None):
    """Reset at ``start`` and step ``modes`` until an outcome: (observations, infos), the reset's first."""
    obs, info = sim.reset(seed=seed, options={"start": start})
    observations, infos = [obs], [info]
    for mode in modes:
        obs, _, terminated, truncated, info = sim.step(mode)
        observations.append(obs)
        infos.append(info)
        if terminated or truncated:
            break
    return observations, infos


def missing(observations) -> int:
    return sum(obs is None for obs in observations)


# ---------------------------------------------------------------- the conditions themselves


def test_default_conditions_are_fault_free_and_flatten_for_metadata():
    assert PlantConditions().metadata() == {
        "condition_occlude_overhead": False, "condition_dropout": 0.0, "condition_latency_steps": 0,
        "condition_mocap_noise_scale": 1.0, "condition_slip_scale": 1.0,
    }
    conditions = PlantConditions(occlude_overhead=True, dropout=0.25, latency_steps=3, mocap_noise_scale=2,
                                 slip_scale=0)
    metadata = conditions.metadata()
    assert metadata["condition_mocap_noise_scale"] == 2.0 and isinstance(metadata["condition_mocap_noise_scale"], float)
    assert all(isinstance(value, (bool, int, float)) for value in metadata.values())


@pytest.mark.parametrize("field, value, message", [
    ("occlude_overhead", 1, r"occlude_overhead must be true or false, got 1"),
    ("dropout", 1.0, r"dropout must be a probability in \[0, 1\), got 1.0"),
    ("dropout", -0.1, r"dropout must be a probability in \[0, 1\), got -0.1"),
    ("dropout", math.nan, r"dropout must be a probability in \[0, 1\), got nan"),
    ("dropout", True, r"dropout must be a probability in \[0, 1\), got True"),
    ("latency_steps", 51, r"latency_steps must be an int in \[0, 50\], got 51"),
    ("latency_steps", -1, r"latency_steps must be an int in \[0, 50\], got -1"),
    ("latency_steps", 2.0, r"latency_steps must be an int in \[0, 50\], got 2.0"),
    ("mocap_noise_scale", -0.5, r"mocap_noise_scale must be a finite number >= 0, got -0.5"),
    ("mocap_noise_scale", math.inf, r"mocap_noise_scale must be a finite number >= 0, got inf"),
    ("slip_scale", "2", r"slip_scale must be a finite number >= 0, got '2'"),
])
def test_bad_conditions_are_refused_by_name(field, value, message):
    with pytest.raises(ValueError, match=message):
        PlantConditions(**{field: value})


def test_the_sim_takes_only_plant_conditions(course):
    with pytest.raises(ValueError, match="conditions must be a PlantConditions, got dict"):
        HexapodSim(course, conditions={"dropout": 0.2})


# ---------------------------------------------------------------- default conditions: runs as before


def test_default_conditions_draw_the_random_stream_the_plant_always_drew():
    """The values were produced by the plant before it had conditions: same start draw, slip, noise and the same
    place in the random stream afterwards."""
    sim = HexapodSim("default", seed=11)
    first, info = sim.reset()
    for mode in (gait.HS, gait.HS, gait.LS, gait.LS, gait.LF, gait.LR, gait.LS, gait.HELP):
        last, *_, info = sim.step(mode)
    assert first.tolist() == [0.3182649162618046, 0.4742957403438044, 0.015025829594337292]
    assert last.tolist() == [0.9010700565450322, 0.48266726207344374, -0.033448746860324174]
    assert info["true_pose"].tolist() == [0.9000144481200412, 0.48414484213639536, -0.04730521760528594]
    assert float(sim._rng.random()) == 0.6910399163187593


def test_default_conditions_measure_every_step(course):
    observations, infos = run(HexapodSim(course, seed=2), [gait.HS, gait.HS] + [gait.LS] * 30)
    assert [info["measured_seq"] for info in infos] == list(range(len(infos)))
    assert all(obs is not None for obs in observations)


# ---------------------------------------------------------------- occlusion


def test_occlude_overhead_hides_the_robot_exactly_while_its_centre_is_under_the_rack(course):
    sim = HexapodSim(course, seed=4, conditions=PlantConditions(occlude_overhead=True))
    observations, infos = run(sim, [gait.LS] * 40)
    assert infos[-1]["outcome"] == "collision" and infos[-1]["hit"] == "wall"  # walked under the rack to the wall
    under = [bool(points_in_polygon(info["true_pose"][:2], course.overhead[0])) for info in infos]
    assert [obs is None for obs in observations] == under
    assert [info["measured_seq"] is None for info in infos] == under
    assert 3 <= sum(under) <= len(under) - 3
    assert missing(run(HexapodSim(course, seed=4), [gait.LS] * 40)[0]) == 0  # off by default


def with_occluded(polygon) -> Course:
    """The default course with one ``[[occluded]]`` region."""
    data = tomllib.loads(resources.files("services.courses").joinpath("default.toml").read_text())
    return Course.from_dict({**copy.deepcopy(data), "occluded": [{"polygon": polygon}]})


def test_a_course_occluded_region_hides_the_robot_without_occlude_overhead():
    blind_spot = [[0.6, 0.0], [0.85, 0.0], [0.85, 0.95], [0.6, 0.95]]
    course = with_occluded(blind_spot)
    observations, infos = run(HexapodSim(course, seed=4), [gait.LS] * 40)
    hidden = [bool(points_in_polygon(info["true_pose"][:2], blind_spot)) for info in infos]
    assert [obs is None for obs in observations] == hidden and 1 <= sum(hidden)
    # the rack hides nothing here: it is not occluded unless occlude_overhead says so
    assert all(obs is not None for obs, info in zip(observations, infos)
               if points_in_polygon(info["true_pose"][:2], course.overhead[0]))


def test_the_reset_pose_is_always_measured_even_when_hidden():
    course = with_occluded([[0.1, 0.1], [0.8, 0.1], [0.8, 0.85], [0.1, 0.85]])  # the whole start region
    sim = HexapodSim(course, seed=0, conditions=PlantConditions(dropout=0.9))
    for _ in range(20):
        obs, info = sim.reset()
        assert obs is not None and info["measured_seq"] == 0
        obs, *_, info = sim.step(gait.HS)
        assert obs is None and info["measured_seq"] is None


# ---------------------------------------------------------------- dropout


def test_dropout_loses_readings_independently_at_its_rate(course):
    sim = HexapodSim(course, gait=NO_SLIP, max_steps=4000, seed=1, conditions=PlantConditions(dropout=0.3))
    observations, infos = run(sim, [gait.HF] * 4000, start=CIRCLING)
    assert infos[-1]["outcome"] == "timeout"
    lost = np.array([obs is None for obs in observations[1:]])
    assert lost.mean() == pytest.approx(0.3, abs=0.03)
    assert np.mean(lost[1:] & lost[:-1]) == pytest.approx(0.09, abs=0.02)  # a loss does not make the next likelier
    assert [info["measured_seq"] for info in infos[1:]] == [None if gone else t for t, gone in enumerate(lost, 1)]


# ---------------------------------------------------------------- latency


@pytest.mark.parametrize("latency", [1, 3])
def test_latency_delivers_the_reading_taken_k_steps_earlier(course, latency):
    modes = [gait.HS, gait.HS] + [gait.LS] * 40
    conditions = PlantConditions(occlude_overhead=True, latency_steps=latency)
    late, late_infos = run(HexapodSim(course, seed=6, conditions=conditions), modes)
    prompt, prompt_infos = run(HexapodSim(course, seed=6, conditions=PlantConditions(occlude_overhead=True)), modes)
    np.testing.assert_array_equal([i["true_pose"] for i in late_infos], [i["true_pose"] for i in prompt_infos])
    assert late_infos[0]["measured_seq"] == 0 and np.array_equal(late[0], prompt[0])
    for t in range(1, len(late)):
        taken = t - latency
        if taken < 1 or prompt[taken] is None:  # nothing yet, or a reading the occlusion lost: never delivered
            assert late[t] is None and late_infos[t]["measured_seq"] is None
        else:
            np.testing.assert_array_equal(late[t], prompt[taken])
            assert late_infos[t]["measured_seq"] == taken
    assert missing(late) > missing(prompt)


# ---------------------------------------------------------------- noise and slip scales


def test_mocap_noise_scale_multiplies_the_measurement_error(course):
    def errors(scale):
        sim = HexapodSim(course, seed=7, conditions=PlantConditions(mocap_noise_scale=scale))
        observations, infos = run(sim, [gait.HS] * 3)
        error = np.array(observations) - [info["true_pose"] for info in infos]
        error[:, 2] = gait.wrap_angle(error[:, 2])
        return error

    base = errors(1.0)
    assert np.all(np.abs(base) > 0)
    np.testing.assert_allclose(errors(5.0), 5.0 * base, rtol=1e-9, atol=1e-12)
    assert np.all(errors(0.0) == 0.0)


def test_slip_scale_multiplies_the_slip_spread(course):
    def advances_and_turns(scale):
        sim = HexapodSim(course, mocap_noise=(0.0, 0.0, 0.0), seed=3, conditions=PlantConditions(slip_scale=scale))
        steps = []
        for _ in range(40):
            observations, _ = run(sim, [gait.HS] * 4, start=(2.1, 0.6, math.pi / 2))
            poses = np.array(observations)
            steps.append(np.column_stack([np.hypot(*np.diff(poses[:, :2], axis=0).T),
                                          gait.wrap_angle(np.diff(poses[:, 2]))]))
        return np.vstack(steps)

    base, scaled = advances_and_turns(1.0), advances_and_turns(2.5)
    params = GaitParams()
    assert base.std(axis=0) == pytest.approx([params.slip_distance_std, params.slip_heading_std], rel=0.3)
    np.testing.assert_allclose(scaled.std(axis=0) / base.std(axis=0), 2.5, rtol=0.05)  # same draws, scaled


def test_slip_scale_zero_walks_the_nominal_kinematics(course):
    sim = HexapodSim(course, mocap_noise=(0.0, 0.0, 0.0), seed=0, conditions=PlantConditions(slip_scale=0.0))
    pose, _ = sim.reset(options={"start": (2.1, 1.2, math.pi / 2)})
    for mode in (gait.HS, gait.HF, gait.LR, gait.LS):
        expected = gait.nominal_pose(pose, mode)
        pose, *_ = sim.step(mode)
        np.testing.assert_allclose(pose, expected, atol=1e-6)


# ---------------------------------------------------------------- rollout


def test_rollout_passes_none_for_a_step_without_measurement_and_records_nan(course):
    seen = []

    def act(pose, height):
        seen.append(None if pose is None else pose.copy())
        return gait.LS

    sim = HexapodSim(course, seed=5, conditions=PlantConditions(occlude_overhead=True, latency_steps=1))
    result = rollout(sim, act, seed=5, start=CORRIDOR_A, feedback="measured")
    missing = [seq is None for seq in result.measured_seq]
    assert result.measured_seq[0] == 0 and missing[1] and sum(missing) >= 4
    assert [pose is None for pose in seen] == missing[:-1]  # the final pose is never acted on
    assert len(result.measured_seq) == len(result.measured_poses) == len(result.true_poses)
    np.testing.assert_array_equal(np.isnan(result.measured_poses).all(axis=1), missing)
    assert not np.isnan(result.measured_poses[~np.array(missing)]).any()
    for t, seq in enumerate(result.measured_seq):
        assert seq is None or seq == t - (t > 0)
    seen.clear()
    watched = rollout(sim, act, seed=5, start=CORRIDOR_A, feedback="true")  # the expert watches the robot itself
    np.testing.assert_array_equal(seen, watched.true_poses[:-1])

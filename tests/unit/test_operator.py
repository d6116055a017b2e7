"""The scripted expert: success rate on every shipped course, human-like variety, and its safety rules."""

import math
from pathlib import Path

import numpy as np
import pytest

from services.courses import load_course, shipped_courses
from services.plant.sim import HexapodSim, rollout
from shared import gait
from shared.operator import ExpertOperator


@pytest.fixture(scope="module")
def course():
    return load_course("default")


def demonstrations(course, runs, seed=0):
    sim = HexapodSim(course)
    expert = ExpertOperator(course)
    results = []
    for index in range(runs):
        expert.reset(seed=seed + 1000 + index)
        results.append(rollout(sim, expert.act, seed=seed + index))
    return results


@pytest.mark.parametrize("name", shipped_courses())
def test_expert_reaches_the_goal_on_every_shipped_course(name):
    runs = demonstrations(load_course(name), 20)
    outcomes = [run.outcome for run in runs]
    assert outcomes.count("goal") >= 19, outcomes
    assert outcomes.count("collision") == 0


#: courses no setting was chosen on, to check the policy on (README, "Two more courses")
VALIDATION_COURSES = sorted((Path(__file__).parents[1] / "data" / "courses").glob("*.toml"))


@pytest.mark.parametrize("path", VALIDATION_COURSES, ids=lambda path: path.stem)
def test_expert_reaches_the_goal_on_every_validation_course(path):
    outcomes = [run.outcome for run in demonstrations(load_course(path), 20)]
    assert outcomes.count("goal") >= 19 and outcomes.count("collision") == 0, outcomes


def test_demonstrations_are_alike_but_not_identical(course):
    runs = demonstrations(course, 10, seed=50)
    assert all(run.outcome == "goal" for run in runs)
    modes = [tuple(run.modes) for run in runs]
    assert len(set(modes)) == 10
    lengths = np.array([len(m) for m in modes])
    assert lengths.max() - lengths.min() <= 0.3 * lengths.mean()
    distances = np.array([run.distance for run in runs])
    assert distances.std() < 0.05 * distances.mean()
    # Everyone ducks before the pipe rack (x = 1.0, nose 0.18 m ahead) but not all at the same spot.
    duck_x = [run.true_poses[int(np.argmax(run.modes == gait.LS))][0] for run in runs]
    assert max(duck_x) < 1.0 - 0.18 and np.ptp(duck_x) > 0.05
    # ... and every run used both turn directions, both heights, and ended walking high.
    for run in runs:
        assert {gait.turn_of(m) for m in run.modes} == {-1, 0, 1}
        assert run.heights[-1] == "high"


def test_expert_is_reproducible_under_seed(course):
    first, again = demonstrations(course, 2, seed=7), demonstrations(course, 2, seed=7)
    for a, b in zip(first, again):
        np.testing.assert_array_equal(a.modes, b.modes)
        np.testing.assert_array_equal(a.true_poses, b.true_poses)


def test_lowers_before_the_overhead_obstacle_and_rises_after(course):
    expert = ExpertOperator(course, seed=0, lower_margin=(0.1, 0.1), rise_margin=(0.05, 0.05), blunder_rate=0.0)
    # Nose at 0.88 m, next step would bring it within 1 cm of the rack at x = 1.0 (route still says high).
    assert gait.is_low(expert.act([0.70, 0.475, 0.0], "high"))
    expert.reset()
    for x in np.arange(0.75, 1.75, 0.1):  # under the rack, and while the tail is still near it
        assert gait.is_low(expert.act([x, 0.475, 0.0], "low")), x
    assert not gait.is_low(expert.act([1.9, 0.475, 0.0], "low"))  # tail 0.22 m past the rack


def test_never_steps_into_anything(course):
    rng = np.random.default_rng(5)
    xmin, ymin, xmax, ymax = course.bounds
    poses = rng.uniform([xmin, ymin, -math.pi], [xmax, ymax, math.pi], size=(3000, 3))
    heights = rng.choice(["high", "low"], size=len(poses))
    free = course.clearance(poses, "high") > 0.01
    chosen = 0
    for pose, height in zip(poses[free][:150], heights[free][:150]):
        expert = ExpertOperator(course, seed=int(rng.integers(1 << 30)))
        mode = expert.act(pose, height)
        if mode == gait.HELP:
            continue
        chosen += 1
        after = gait.nominal_pose(pose, mode, expert.gait_params)
        assert course.clearance(after, gait.height_of(mode)) > 0.0, (pose, height, mode)
    assert chosen >= 140


def test_calls_for_help_when_every_step_would_hit(course):
    expert = ExpertOperator(course, seed=0)
    # Nose 5 mm from the west wall: even a turn step advances a few centimetres.
    assert expert.act([0.025 + 0.18 + 0.005, 0.475, math.pi], "high") == gait.HELP


def test_backs_off_a_wall_it_is_already_too_close_to(course):
    expert = ExpertOperator(course, seed=0, blunder_rate=0.0)
    # Heading into the hall's north wall at 33°, front corner 2.7 cm from it: turning right moves away.
    mode = expert.act([3.339, 3.811 - 1.0, 0.585], "high")
    assert gait.turn_of(mode) == -1


def test_bad_inputs(course):
    expert = ExpertOperator(course, seed=0)
    with pytest.raises(ValueError, match="height"):
        expert.act([0.4, 0.475, 0.0], "medium")
    with pytest.raises(ValueError, match="true_pose"):
        expert.act([0.4, 0.475], "high")


def test_without_a_pose_it_acts_on_the_last_pose_it_had(course):
    seen, blind = ExpertOperator(course, seed=0, blunder_rate=0.0), ExpertOperator(course, seed=0, blunder_rate=0.0)
    pose = [0.4, 0.475, 0.3]  # heading off the route: it turns right to come back
    assert blind.act(pose, "high") == seen.act(pose, "high")
    assert blind.act(None, "high") == seen.act(pose, "high") == gait.HR
    blind.reset()
    with pytest.raises(ValueError, match="had none"):
        blind.act(None, "high")

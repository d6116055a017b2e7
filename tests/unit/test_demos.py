"""Demonstrations from the plant's poses: the executed mode of pose t+1 is the command at pose t; the usable rule."""

import numpy as np
import pytest

from shared import demos, gait
from shared import messages as msg


def pose(seq, x, mode=gait.HS, episode="e1", robot="hex1", source="operator"):
    return msg.Pose(robot=robot, episode=episode, seq=seq, stamp=float(seq), x=x, y=2 * x, theta=0.1 * x,
                    measured_seq=seq, height="high", mode=mode, source="" if seq == 0 else source)


def test_each_pose_pairs_with_the_mode_executed_from_it():
    poses = [pose(0, 0.0), pose(1, 1.0, gait.HF), pose(2, 2.0, gait.LS), pose(3, 3.0, gait.HR)]
    demo = demos.from_poses(poses)
    np.testing.assert_allclose(demo.Z, [[0.0, 0.0, 0.0], [1.0, 2.0, 0.1], [2.0, 4.0, 0.2]])
    np.testing.assert_array_equal(demo.C, [gait.HF, gait.LS, gait.HR])
    assert demo.previous_mode == gait.HS and demo.episode == "e1" and demo.robot == "hex1"
    assert demo.sources == ("operator",) * 3


def test_republished_and_reordered_poses_count_once():
    poses = [pose(2, 2.0, gait.LS), pose(0, 0.0), pose(0, 0.0), pose(1, 1.0, gait.HF), pose(1, 1.0, gait.HF)]
    demo = demos.from_poses(poses)
    np.testing.assert_array_equal(demo.C, [gait.HF, gait.LS])
    np.testing.assert_allclose(demo.Z[:, 0], [0.0, 1.0])


def test_a_call_for_help_ends_the_demonstration_without_a_mode():
    demo = demos.from_poses([pose(0, 0.0), pose(1, 1.0, gait.HF), pose(2, 1.0, gait.HELP, source="policy")])
    np.testing.assert_array_equal(demo.C, [gait.HF])
    assert demo.Z.shape == (1, 3)


def test_the_reset_pose_alone_is_an_empty_demonstration():
    demo = demos.from_poses([pose(0, 0.0)])
    assert demo.Z.shape == (0, 3) and demo.C.shape == (0,)


@pytest.mark.parametrize("poses, match", [
    ([], "no pose"),
    ([pose(0, 0.0), pose(1, 1.0, robot="hex2")], "several robots"),
    ([pose(0, 0.0), pose(1, 1.0, episode="e2")], "episodes"),
    ([pose(0, 0.0), pose(1, 1.0), pose(3, 3.0)], "poses 2 of episode e1 are missing"),
    ([pose(1, 1.0), pose(2, 2.0)], "poses 0 of episode"),
])
def test_a_sequence_that_is_not_one_whole_episode_is_refused(poses, match):
    with pytest.raises(ValueError, match=match):
        demos.from_poses(poses)


def test_usable_means_complete_successful_and_long_enough():
    assert demos.unusable_reason(True, "goal", demos.MIN_STEPS) is None
    assert "incomplete" in demos.unusable_reason(False, "goal", 50)
    assert "'collision'" in demos.unusable_reason(True, "collision", 50)
    assert "fewer than" in demos.unusable_reason(True, "goal", demos.MIN_STEPS - 1)


def unmeasured(seq, mode=gait.HS):
    return msg.Pose(robot="hex1", episode="e1", seq=seq, stamp=float(seq), x=None, y=None, theta=None,
                    measured_seq=None, height="high", mode=mode, source="operator")


def test_a_step_without_measurement_is_a_nan_row_and_a_late_one_lands_on_its_step():
    late = msg.Pose(robot="hex1", episode="e1", seq=3, stamp=3.0, x=1.0, y=2.0, theta=0.1, measured_seq=1,
                    height="high", mode=gait.LS, source="operator")  # measured after step 1
    demo = demos.from_poses([pose(0, 0.0), unmeasured(1, gait.HF), unmeasured(2, gait.LS), late,
                             pose(4, 4.0, gait.HR)])
    np.testing.assert_array_equal(demo.C, [gait.HF, gait.LS, gait.LS, gait.HR])
    np.testing.assert_allclose(demo.Z[[0, 1]], [[0.0, 0.0, 0.0], [1.0, 2.0, 0.1]])
    assert np.isnan(demo.Z[2]).all() and np.isnan(demo.Z[3]).all()


def test_duplicates_are_dropped_the_first_kept_and_each_drop_says_why():
    Z, C = np.arange(12.0).reshape(4, 3), np.array([1, 2, 2, 1])
    same = demos.training_digest(Z, C, gait.HS)
    assert same == demos.training_digest(Z.copy(), C.copy(), gait.HS)
    assert same != demos.training_digest(Z, C, gait.LS) != demos.training_digest(Z + 1e-9, C, gait.HS)
    kept, dropped = demos.drop_duplicates([
        demos.Candidate("a", "default", 0, same),
        demos.Candidate("b", "default", 1, "other"),
        demos.Candidate("a2", "default", 7, same),               # the same training sequence as a
        demos.Candidate("b2", "default", 1, "third"),            # the same course and seed as b
        demos.Candidate("m", "mirrored", 1, "fourth"),           # seed 1 of another course
        demos.Candidate("i", "default", 0, "fifth", demos.INTERVENTION),  # told where to start: not a repeat
        demos.Candidate("u", "default", None, None),
    ])
    assert kept == ["a", "b", "m", "i", "u"]
    assert dropped == {"a2": "identical to a (the same training sequence)",
                       "b2": "course 'default' seed 1 repeats b"}


def test_next_seeds_continue_after_the_highest_recorded():
    assert demos.next_seeds([], 3) == [0, 1, 2]
    assert demos.next_seeds({0, 1, 2, 5}, 2) == [6, 7]
    assert demos.next_seeds({0, 1}, 2, at_least=10) == [10, 11]

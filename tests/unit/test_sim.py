"""The pymunk plant: collision semantics per gait height, outcomes, noise, determinism, and `mimic sim`."""

import json
import math

import numpy as np
import pytest

from services import cli
from services.courses import load_course
from services.plant.sim import HexapodSim, rollout
from shared import gait
from shared.gait import GaitParams

NO_SLIP = GaitParams(slip_distance_std=0.0, slip_heading_std=0.0, slip_lateral_std=0.0)


@pytest.fixture(scope="module")
def course():
    return load_course("default")


def walk(sim, start, mode, max_steps=40):
    """Step ``mode`` from ``start`` until an outcome; return (outcome, info, steps)."""
    sim.reset(options={"start": start})
    for count in range(1, max_steps + 1):
        _, _, terminated, truncated, info = sim.step(mode)
        if terminated or truncated:
            return info["outcome"], info, count
    return None, info, max_steps


def test_high_gait_hits_the_overhead_obstacle(course):
    sim = HexapodSim(course, gait=NO_SLIP, seed=0)
    outcome, info, steps = walk(sim, (0.4, 0.475, 0.0), gait.HS)
    assert (outcome, info["hit"], info["height"]) == ("collision", "overhead", "high")
    # The rack starts at x = 1.0 and the nose is 0.18 m ahead of the centre: stopped at first contact.
    assert info["true_pose"][0] == pytest.approx(1.0 - 0.18, abs=0.01)
    assert steps == 4  # x = 0.4 + 3 * 0.11 = 0.73 is clear, the fourth step reaches the rack


def test_low_gait_passes_under_and_stops_at_the_wall(course):
    sim = HexapodSim(course, gait=NO_SLIP, seed=0)
    outcome, info, _ = walk(sim, (0.4, 0.475, 0.0), gait.LS)
    assert (outcome, info["hit"], info["height"]) == ("collision", "wall", "low")
    assert info["true_pose"][0] == pytest.approx(2.6 - 0.025 - 0.18, abs=0.01)  # far wall of corridor A


def test_standing_up_under_the_overhead_collides(course):
    sim = HexapodSim(course, gait=NO_SLIP, seed=0)
    sim.reset(options={"start": (0.65, 0.475, 0.0)})
    assert [sim.step(gait.LS)[4]["outcome"] for _ in range(6)] == [None] * 6
    _, _, terminated, _, info = sim.step(gait.HS)
    assert terminated and (info["outcome"], info["hit"]) == ("collision", "overhead")
    stood = 0.65 + 6 * 0.11 * 0.85
    assert stood <= info["true_pose"][0] <= stood + 0.11 / sim.substeps + 1e-6  # stopped in the first sub-step


@pytest.mark.parametrize("mode", [gait.HS, gait.LS])
def test_walls_stop_both_gaits(course, mode):
    outcome, info, _ = walk(HexapodSim(course, seed=1), (0.4, 0.475, math.pi), mode)
    assert (outcome, info["hit"]) == ("collision", "wall")


@pytest.mark.parametrize("mode", [gait.HS, gait.LS])
def test_low_obstacles_stop_both_gaits(course, mode):
    outcome, info, _ = walk(HexapodSim(course, seed=1), (2.45, 2.05, 0.0), mode)
    assert (outcome, info["hit"]) == ("collision", "low")
    assert info["true_pose"][0] == pytest.approx(2.9 - 0.18, abs=0.02)


def test_goal_detection(course):
    sim = HexapodSim(course, gait=NO_SLIP, seed=0)
    sim.reset(options={"start": (3.62, 2.1, 0.0)})
    _, reward, terminated, truncated, info = sim.step(gait.HS)
    assert (reward, terminated, truncated, info["outcome"]) == (0.0, True, False, "goal")
    assert course.in_goal(info["true_pose"][:2])
    with pytest.raises(RuntimeError, match="ended with 'goal'"):
        sim.step(gait.HS)


def test_help_ends_the_run(course):
    sim = HexapodSim(course, seed=0)
    _, info0 = sim.reset()
    assert info0["outcome"] is None
    _, _, terminated, truncated, info = sim.step(gait.HELP)
    assert terminated and not truncated and info["outcome"] == "help" and info["steps"] == 1
    np.testing.assert_array_equal(info["true_pose"], info0["true_pose"])
    with pytest.raises(RuntimeError, match="call reset"):
        sim.step(gait.HS)


def test_timeout_and_bad_commands(course):
    sim = HexapodSim(course, max_steps=3, seed=0)
    with pytest.raises(RuntimeError, match="reset"):
        sim.step(gait.HS)
    sim.reset()
    with pytest.raises(ValueError, match="unknown mode code"):
        sim.step(9)
    steps = [sim.step(gait.HF) for _ in range(3)]
    assert [(terminated, truncated, info["outcome"]) for _, _, terminated, truncated, info in steps] == [
        (False, False, None), (False, False, None), (False, True, "timeout")]
    with pytest.raises(ValueError, match="mocap_noise"):
        HexapodSim(course, mocap_noise=(0.1, -1.0, 0.0))
    with pytest.raises(ValueError, match="overlaps"):
        sim.reset(options={"start": (0.0, 0.0, 0.0)})
    with pytest.raises(ValueError, match="x, y, θ"):
        sim.reset(options={"start": (1.0, 2.0)})
    with pytest.raises(ValueError, match=r"unknown reset option\(s\) \['pose'\]; the only option is 'start'"):
        sim.reset(options={"pose": (2.1, 1.2, 0.0)})


def test_slip_free_steps_follow_the_nominal_kinematics(course):
    sim = HexapodSim(course, gait=NO_SLIP, mocap_noise=(0.0, 0.0, 0.0), seed=0)
    pose, _ = sim.reset(options={"start": (2.1, 1.2, math.pi / 2)})
    for mode in (gait.HS, gait.HF, gait.LR, gait.LS):
        expected = gait.nominal_pose(pose, mode, NO_SLIP)
        pose, _, _, _, info = sim.step(mode)
        assert info["outcome"] is None and info["height"] == gait.height_of(mode)
        np.testing.assert_allclose(pose, expected, atol=1e-6)


def test_slip_noise_statistics(course):
    params = GaitParams()
    sim = HexapodSim(course, gait=params, mocap_noise=(0.0, 0.0, 0.0), seed=3)
    advances, turns = [], []
    for _ in range(40):
        pose, _ = sim.reset(options={"start": (2.1, 0.6, math.pi / 2)})
        for _ in range(4):
            new_pose, *_ = sim.step(gait.HS)
            advances.append(np.hypot(*(new_pose[:2] - pose[:2])))
            turns.append(gait.wrap_angle(new_pose[2] - pose[2]))
            pose = new_pose
    assert np.mean(advances) == pytest.approx(params.step_length, abs=0.003)
    assert np.std(advances) == pytest.approx(params.slip_distance_std, rel=0.3)
    assert np.std(turns) == pytest.approx(params.slip_heading_std, rel=0.3)


def test_mocap_noise_statistics(course):
    stds = np.array([0.01, 0.02, 0.05])
    sim = HexapodSim(course, mocap_noise=tuple(stds), seed=7)
    sim.reset(options={"start": (2.1, 1.2, 3.1)})
    errors = []
    for _ in range(800):
        measured, *_, info = sim.step(gait.HELP)
        errors.append(measured - info["true_pose"])
        sim.reset(options={"start": (2.1, 1.2, 3.1)})
    errors = np.array(errors)
    errors[:, 2] = gait.wrap_angle(errors[:, 2])
    np.testing.assert_allclose(errors.std(axis=0), stds, rtol=0.12)
    assert np.all(np.abs(errors.mean(axis=0)) < 4 * stds / np.sqrt(len(errors)))


def test_determinism_under_seed(course):
    modes = [gait.HS] * 3 + [gait.LS] * 5 + [gait.LF] * 2

    def run(seed):
        sim = HexapodSim(course, seed=seed)
        poses = [sim.reset()[0]]
        poses += [sim.step(m)[0] for m in modes]
        return np.array(poses)

    first = run(11)
    assert first.shape == (11, 3)
    np.testing.assert_array_equal(first, run(11))
    assert not np.allclose(run(11), run(12))
    sim = HexapodSim(course, seed=5)
    first = sim.reset(seed=99)[0]
    sim.step(gait.HS)
    np.testing.assert_array_equal(sim.reset(seed=99)[0], first)


def test_reset_without_a_seed_keeps_the_random_stream(course):
    """gymnasium: seed=None continues the stream of the construction (or of the last seeded reset)."""
    def episodes(sim, seeds):
        return [np.vstack([sim.reset(seed=seed)[0], *(sim.step(gait.HS)[0] for _ in range(3))]) for seed in seeds]

    continued = episodes(HexapodSim(course, seed=21), [None, None])
    assert not np.allclose(continued[0], continued[1])  # the second episode draws on, it does not restart
    np.testing.assert_array_equal(episodes(HexapodSim(course, seed=21), [None, None]), continued)
    reseeded = episodes(HexapodSim(course, seed=0), [21, None])
    np.testing.assert_array_equal(reseeded, continued)  # a seeded reset restarts the stream, None goes on


def test_rollout_records_a_consistent_run(course):
    sim = HexapodSim(course, seed=0)
    script = iter([gait.HS, gait.HS, gait.LS, gait.HELP])
    run = rollout(sim, lambda pose, height: next(script), seed=4)
    assert run.outcome == "help"
    assert run.true_poses.shape == run.measured_poses.shape == (5, 3)
    assert run.modes.tolist() == [1, 1, 4, -1] and run.heights == ["high", "high", "high", "low", "low"]
    assert run.distance == pytest.approx(np.sum(np.linalg.norm(np.diff(run.true_poses[:, :2], axis=0), axis=1)))
    assert np.all(np.abs(run.true_poses[:, 2]) <= math.pi)


def test_mimic_sim_json_end_to_end(capsys, tmp_path):
    figure = tmp_path / "sim.png"
    assert cli.main(["sim", "--runs", "3", "--seed", "1", "--json", "--plot", str(figure)]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert set(summary) == {"runs", "success", "collision", "help", "timeout", "mean_distance"}
    assert summary["runs"] == 3 and summary["success"] == 3
    assert summary["success"] + summary["collision"] + summary["help"] + summary["timeout"] == 3
    assert 4.5 < summary["mean_distance"] < 6.5
    assert figure.stat().st_size > 10_000


def test_mimic_sim_rejects_a_bad_course(capsys):
    with pytest.raises(SystemExit) as refused:  # argparse's --course check: usage, the reason, exit 2
        cli.main(["sim", "--course", "nowhere", "--runs", "1"])
    assert refused.value.code == 2
    assert "unknown course" in capsys.readouterr().err

"""The 1-D pipe robot of §4: demonstrator rule, plant, demonstrations' indexing convention, imitation metrics,
the experiment's presets."""

import numpy as np
import pytest

from shared.pipe import (
    AUTHORS,
    DEFAULT,
    FAST,
    SLOW,
    DemonstratorRule,
    ImitationRun,
    PipeRobot,
    generate_demonstrations,
    preset_setup,
    run_experiment,
)


def test_rule_slows_inside_the_bumps_around_each_point_of_interest():
    rule = DemonstratorRule()
    # N(x; p, 1) > 0.3 (the other bump adds ~1e-4) <=> |x - p| < sqrt(-2 ln(0.3 sqrt(2π))) = 0.7551
    half_width = np.sqrt(-2.0 * np.log(0.3 * np.sqrt(2.0 * np.pi)))
    for p in (2.0, 6.0):
        assert rule(p) == SLOW
        assert rule(p + half_width - 0.01) == SLOW and rule(p - half_width + 0.01) == SLOW
        assert rule(p + half_width + 0.01) == FAST and rule(p - half_width - 0.01) == FAST
    assert rule(0.0) == FAST and rule(4.0) == FAST and rule(10.0) == FAST
    np.testing.assert_allclose(rule.score(2.0), 1 / np.sqrt(2 * np.pi) + np.exp(-8) / np.sqrt(2 * np.pi))
    assert DemonstratorRule(points=(3.0,))(3.0) == SLOW and DemonstratorRule(points=(3.0,))(2.0) == FAST


def test_robot_moves_at_the_mode_speed_and_is_reproducible_under_a_seed():
    robot = PipeRobot(noise_std=0.0, max_steps=2)
    x, info = robot.reset(seed=1)
    assert x.tolist() == [0.0] and info == {"t": 0}
    x, reward, terminated, truncated, _ = robot.step(FAST)
    assert x[0] == pytest.approx(0.25) and reward == 0.0 and not terminated and not truncated
    x, *_, truncated, _ = robot.step(SLOW)
    assert x[0] == pytest.approx(0.30) and truncated
    noisy = PipeRobot()
    runs = [[noisy.reset(seed=7)[0][0]] + [noisy.step(FAST)[0][0] for _ in range(5)] for _ in range(2)]
    assert runs[0] == runs[1]
    assert np.std(np.diff(runs[0])) == pytest.approx(0.001, rel=0.9)


def test_reset_without_a_seed_keeps_the_random_stream_and_takes_a_start_option():
    def episode(robot, seed=None, options=None):
        return [robot.reset(seed=seed, options=options)[0][0]] + [robot.step(FAST)[0][0] for _ in range(4)]

    robot = PipeRobot(seed=3)
    first, second = episode(robot), episode(robot)
    assert first[0] == second[0] == 0.0 and first != second  # the second episode draws on, it does not restart
    fresh = PipeRobot(seed=0)
    assert [episode(fresh, seed=3), episode(fresh)] == [first, second]  # a seeded reset restarts the stream
    assert episode(PipeRobot(seed=3), options={"start": 4.0})[0] == 4.0
    assert episode(PipeRobot(start=1.5), options={"start": None})[0] == 1.5


def test_robot_rejects_bad_modes_options_and_stepping_before_reset():
    with pytest.raises(ValueError, match="reset"):
        PipeRobot().step(FAST)
    robot = PipeRobot()
    robot.reset(seed=0)
    with pytest.raises(ValueError, match="mode must be"):
        robot.step(3)
    with pytest.raises(ValueError, match="speeds"):
        PipeRobot(speeds=(1.0,))
    with pytest.raises(ValueError, match=r"unknown reset option\(s\) \['x0'\]; the only option is 'start'"):
        robot.reset(options={"x0": 1.0})
    for bad in (float("nan"), "2", [1.0]):
        with pytest.raises(ValueError, match="start must be a finite number"):
            robot.reset(options={"start": bad})


def test_demonstrations_follow_the_commanded_at_pose_convention():
    demos = generate_demonstrations(n_demos=3, n_steps=100, rng=np.random.default_rng(0))
    assert len(demos) == 3
    rule = DemonstratorRule()
    for Z, C in demos:
        assert Z.shape == (100, 1) and C.shape == (100,) and Z[0, 0] == 0.0
        np.testing.assert_array_equal(C, rule(Z[:, 0]))  # C[t] decided at Z[t]
        speed = np.where(C[:-1] == FAST, 0.25, 0.05)  # ... and drives Z[t] -> Z[t+1]
        np.testing.assert_allclose(np.diff(Z[:, 0]), speed, atol=0.005)
        assert {FAST, SLOW} == set(C.tolist())
        assert 12.0 < Z[-1, 0] < 13.5  # 2 slow zones of ~30 steps, the rest fast
    again = generate_demonstrations(n_demos=3, n_steps=100, rng=np.random.default_rng(0))
    assert all(np.array_equal(a[0], b[0]) for a, b in zip(demos, again))
    with pytest.raises(ValueError, match="n_steps"):
        generate_demonstrations(n_steps=1)


def test_imitation_run_metrics():
    run = ImitationRun(
        positions=np.array([0.0, 1.8, 2.1, 5.5, 9.0]),
        measurements=np.zeros(5),
        modes=np.array([FAST, SLOW, SLOW, FAST, FAST]),
        demonstrator_modes=np.array([FAST, SLOW, SLOW, SLOW, FAST]),
        probabilities=np.zeros((5, 2)),
        step_seconds=np.zeros(5),
    )
    assert run.mode_agreement == pytest.approx(0.8)
    assert run.slowed_at((2.0, 6.0)) == [2.0]


def test_presets_are_set_ups_that_overrides_leave_intact():
    authors = preset_setup(AUTHORS)
    assert authors.sensor is None and authors.training["bandwidth"] ** 2 == pytest.approx(0.0005)
    changed = authors.override(filter={"n_particles": 80}, training={"nu": 0.1}, n_demos=3)
    assert changed.filter["n_particles"] == 80 and changed.filter["radius"] == 0.5 and changed.n_demos == 3
    assert changed.training == {"bandwidth": authors.training["bandwidth"], "nu": 0.1, "solver": "interior"}
    assert preset_setup(AUTHORS) == authors and authors.filter["n_particles"] == 50
    assert preset_setup(DEFAULT).sensor == {"std": 0.05, "outlier_std": 0.001}
    with pytest.raises(ValueError, match=r"unknown pipe preset 'matlab'; expected one of \('default', 'authors'\)"):
        preset_setup("matlab")


@pytest.mark.parametrize("seed, points", [(31, (2.0, 6.0)), (32, (3.0, 7.0)), (33, (1.5, 5.0))])
def test_the_authors_set_up_imitates_with_uniform_candidate_modes_not_with_modes_drawn_from_T(seed, points):
    setup = preset_setup(AUTHORS)  # Algorithm 3 with the authors' uniform candidate modes
    uniform = run_experiment(setup, points, seed).run
    drawn_from_T = run_experiment(setup.override(filter={"candidate_modes": "transition"}), points, seed).run
    np.testing.assert_array_equal(uniform.measurements, uniform.positions)  # the true positions, as they fed them
    # measured on these seeds: uniform 1.00, 0.99, 1.00, slowing at both points; drawn from T 0.83, 0.82, 0.81
    # (each slow zone left late)
    assert uniform.mode_agreement >= 0.97 and uniform.slowed_at(points) == list(points)
    assert drawn_from_T.mode_agreement <= 0.9 and drawn_from_T.mode_agreement <= uniform.mode_agreement - 0.1


@pytest.mark.parametrize("seed", [34, 35, 36])
def test_the_default_set_up_imitates_with_importance_propagation(seed):
    """Algorithm 3 on the default preset (noisy readings with outliers) keeps the ≥ 0.97 of the authors' set-up.
    Measured on these seeds at (2.5, 6.5): 0.99, 0.99, 0.98, slowing at both points."""
    points = (2.5, 6.5)
    run = run_experiment(preset_setup(DEFAULT).override(filter={"propagation": "importance"}), points, seed).run
    assert run.mode_agreement >= 0.97 and run.slowed_at(points) == list(points)

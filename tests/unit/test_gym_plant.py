"""GymPlant (services/plant/gym.py) on a real Gymnasium env: its outcomes, its conditions, the action <-> mode rule,
the expert loader, and the rollout and trial runner that drive it as they drive the hexapod."""

from __future__ import annotations

import numpy as np
import pytest

gymnasium = pytest.importorskip("gymnasium")

from services.experiment import offline  # noqa: E402
from services.plant.gym import GymOperator, GymPlant, action_of_mode, load_expert, mode_of_action  # noqa: E402
from services.plant.sim import PlantConditions, rollout  # noqa: E402
from shared import gait  # noqa: E402


def pump(env, observation):
    """Push in the direction the car moves (MountainCar's energy pumping): it reaches the flag in ~100 steps."""
    return 2 if observation[1] >= 0 else 0


def coast(env, observation):
    return 1


def run(plant, expert, seed=3):
    return rollout(plant, GymOperator(plant, expert).act, seed=seed)


def test_success_when_it_terminates_at_or_above_the_success_return():
    plant = GymPlant("MountainCar-v0", success_return=-200.0)
    result = run(plant, pump)
    assert result.outcome == "success"
    assert result.episode_return == -len(result.modes) > -200
    assert result.distance is None and set(result.heights) == {None}


def test_failure_when_it_terminates_below_the_success_return():
    result = run(GymPlant("MountainCar-v0", success_return=0.0), pump)
    assert result.outcome == "failure" and result.episode_return < 0.0


def test_the_default_success_return_is_the_specs_reward_threshold():
    assert GymPlant("MountainCar-v0").success_return == -110.0


def test_timeout_when_truncated_below_the_success_return():
    result = run(GymPlant("MountainCar-v0"), coast)
    assert result.outcome == "timeout" and len(result.modes) == 200 and result.episode_return == -200.0
    short = run(GymPlant("MountainCar-v0", success_return=0.0, max_steps=20), coast)
    assert short.outcome == "timeout" and len(short.modes) == 20


def test_success_when_truncated_at_the_success_return():
    """CartPole's success: balancing until the step limit (the experts' outcome rule)."""
    result = run(GymPlant("CartPole-v1", max_steps=30, success_return=30.0), lambda env, o: int(o[2] + o[3] > 0))
    assert result.outcome == "success" and len(result.modes) == 30


def test_help_ends_the_run_without_stepping_the_env():
    plant = GymPlant("MountainCar-v0")
    first, _ = plant.reset(seed=1)
    observation, reward, terminated, truncated, info = plant.step(gait.HELP)
    assert info["outcome"] == "help" and terminated and not truncated and reward == 0.0
    np.testing.assert_array_equal(observation, first)
    with pytest.raises(RuntimeError, match="ended with 'help'"):
        plant.step(1)


def test_reset_seed_gives_the_envs_start_and_the_same_run():
    plant = GymPlant("MountainCar-v0", success_return=-200.0)
    first, second = run(plant, pump, seed=5), run(plant, pump, seed=5)
    np.testing.assert_array_equal(first.true_poses, second.true_poses)
    env = gymnasium.make("MountainCar-v0")
    np.testing.assert_array_equal(first.true_poses[0], env.reset(seed=5)[0])
    assert not np.array_equal(run(plant, pump, seed=6).true_poses[0], first.true_poses[0])


def test_actions_are_modes_one_up():
    assert [mode_of_action(a) for a in range(6)] == list(gait.WALK_MODES)
    assert action_of_mode(3) == 2
    for bad in (-1, 6, 1.0, True):
        with pytest.raises(ValueError, match="action must be an integer"):
            mode_of_action(bad)
    with pytest.raises(ValueError, match="calls for help"):
        action_of_mode(gait.HELP)
    plant = GymPlant("MountainCar-v0")
    plant.reset(seed=0)
    assert plant.modes == (1, 2, 3)
    with pytest.raises(ValueError, match="actions 0..2"):
        plant.step(4)


def test_observation_noise_dropout_and_latency():
    clean = run(GymPlant("MountainCar-v0", success_return=-200.0), pump)
    noisy = run(GymPlant("MountainCar-v0", success_return=-200.0, observation_noise=(0.01, 0.001),
                         conditions=PlantConditions(dropout=0.3, mocap_noise_scale=2.0)), pump)
    np.testing.assert_array_equal(noisy.true_poses, clean.true_poses)  # the expert sees the true state
    lost = np.isnan(noisy.measured_poses).all(axis=1)
    assert not lost[0] and 0.15 < lost[1:].mean() < 0.45
    error = (noisy.measured_poses - noisy.true_poses)[~lost]
    np.testing.assert_allclose(error.std(axis=0), [0.02, 0.002], rtol=0.3)
    late = run(GymPlant("MountainCar-v0", success_return=-200.0, conditions=PlantConditions(latency_steps=2)), pump)
    assert late.measured_seq[:4] == [0, None, None, 1]
    np.testing.assert_array_equal(late.measured_poses[3], late.true_poses[1])


@pytest.mark.parametrize("conditions", [PlantConditions(occlude_overhead=True), PlantConditions(slip_scale=2.0)])
def test_the_hexapods_conditions_are_refused(conditions):
    with pytest.raises(ValueError, match="hexapod's course and gait"):
        GymPlant("MountainCar-v0", conditions=conditions)


def test_bad_envs_and_settings_are_refused():
    with pytest.raises(ValueError, match="Discrete action space"):
        GymPlant("Pendulum-v1", success_return=0.0)
    with pytest.raises(ValueError, match="no reward_threshold"):
        GymPlant(gymnasium.envs.classic_control.MountainCarEnv())  # no spec: no reward_threshold
    with pytest.raises(ValueError, match="observation_noise"):
        GymPlant("MountainCar-v0", observation_noise=(0.1, 0.1, 0.1))
    with pytest.raises(ValueError, match="start=None"):
        GymPlant("MountainCar-v0").reset(seed=0, options={"start": (0.0, 0.0)})
    with pytest.raises(RuntimeError, match="reset"):
        GymPlant("MountainCar-v0").step(1)


def test_the_operator_refuses_an_answer_that_is_no_action():
    plant = GymPlant("MountainCar-v0")
    with pytest.raises(ValueError, match="must answer an action in 0..2"):
        run(plant, lambda env, observation: 3)
    with pytest.raises(ValueError, match="callable"):
        GymOperator(plant, "pump")


def test_a_sloppy_operator_mixes_random_actions_in():
    plant = GymPlant("MountainCar-v0", max_steps=200)
    operator = GymOperator(plant, coast, random_actions=0.5)
    operator.reset(seed=0)
    modes = rollout(plant, operator.act, seed=0).modes
    assert 0.2 < np.mean(modes != 2) < 0.5  # half of the steps random, a third of those the expert's own


def test_load_expert_from_a_module_and_from_a_file(tmp_path):
    assert load_expert("services.plant.gym:mode_of_action") is mode_of_action
    path = tmp_path / "experts.py"
    path.write_text("def push_right(env, observation):\n    return 2\n")
    expert = load_expert(f"{path}:push_right")
    assert expert(None, np.zeros(2)) == 2


def test_load_expert_errors_say_what_is_wrong(tmp_path):
    (tmp_path / "broken.py").write_text("raise RuntimeError('no')\n")
    (tmp_path / "values.py").write_text("speed = 3\n")
    cases = {
        "pump": "'module:function' or 'path/to/file.py:function'",
        "a:b:c": "'module:function'",
        "no_such_module_here:f": "cannot be imported",
        "services.plant.gym:no_such": "has no attribute 'no_such'",
        f"{tmp_path / 'missing.py'}:f": "does not exist",
        f"{tmp_path / 'broken.py'}:f": "failed to load: RuntimeError: no",
        f"{tmp_path / 'values.py'}:speed": "not a callable",
    }
    for spec, message in cases.items():
        with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)").replace(".", r"\.")):
            load_expert(spec)


def test_the_trial_runner_and_the_demonstrations_drive_a_gym_plant():
    plant = GymPlant("MountainCar-v0", success_return=-200.0)
    demos = offline.expert_demonstrations(None, 3, seed=0, sim=plant, expert=GymOperator(plant, pump),
                                          feedback="true")
    assert demos.outcomes == ["success"] * 3 and len(demos.pairs) == 3
    Z, C = demos.pairs[0]
    assert Z.shape == (len(C), 2) and set(C.tolist()) <= {1, 3}

    class Replay:
        """A policy that answers the expert's mode: the runner drives it through the episode rule."""
        kind = "replay"

        def reset(self, pose, initial_mode, seed=None, course=None):
            assert course is None and initial_mode == gait.HS

        def act(self, pose, lag=0):
            from shared.policy import PolicyDecision
            return PolicyDecision(mode_of_action(pump(None, pose)), {1: 1.0}, 1.0, tuple(pose), (0.0, 0.0))

    trials = offline.run_trials(Replay, None, [None, None], seed=0, sim=plant)
    assert [t.outcome for t in trials] == ["success", "success"]
    assert trials[0].to_dict()["return"] == -trials[0].steps and trials[0].to_dict()["start"] is None


def test_the_expert_acts_on_the_last_observation_when_one_is_lost():
    plant = GymPlant("MountainCar-v0", success_return=-200.0)
    seen = []
    operator = GymOperator(plant, lambda env, observation: seen.append(observation.copy()) or 2)
    operator.reset(seed=0)
    with pytest.raises(ValueError, match="had none"):
        operator.act(None)
    operator.act(np.array([-0.5, 0.01]))
    operator.act(None)
    assert np.array_equal(seen[1], [-0.5, 0.01])
    operator.reset(seed=0)
    with pytest.raises(ValueError, match="had none"):  # a new run starts with no observation
        operator.act(None)


def test_the_experts_trials_run_a_gym_plant_through_its_dropouts():
    plant = GymPlant("MountainCar-v0", success_return=-200.0, conditions=PlantConditions(dropout=0.3))
    trials = offline.expert_trials(None, [None, None], seeds=[3, 4], sim=plant, expert=GymOperator(plant, pump))
    assert [t.policy for t in trials] == ["expert", "expert"] and all(t.start is None for t in trials)
    assert np.isnan(trials[0].poses).any()  # lost readings, and the expert drove on
    row = offline.summarise_trials(trials)
    assert row["success"] + row["failure"] + row["timeout"] == 2 and row["help"] == 0
    assert set(row) == {"success", "failure", "help", "timeout", "return_success", "return_other"}


def test_improve_learns_only_from_takeovers_the_operator_brought_home():
    from services.experiment.gym_offline import usable_takeover

    segment = (np.zeros((5, 2)), np.ones(5, int))
    assert usable_takeover({"outcome": "success", "segment": segment})
    for outcome in ("failure", "timeout"):  # the operator took over too late: a crash is no demonstration
        assert not usable_takeover({"outcome": outcome, "segment": segment})
    assert not usable_takeover({"outcome": "success", "segment": (np.zeros((1, 2)), np.ones(1, int))})

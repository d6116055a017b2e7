"""The commands take any robot (issue #28, item 3): which course a robot's plants run, the settings every plant and
teleop of its stack gets, and its tables (a Gymnasium robot's outcomes success / failure / help / timeout)."""

from __future__ import annotations

import numpy as np
import pytest

from services.commands.experiment import format_table
from services.commands.improve import table as rounds_table
from services.commands.stress import markdown_table
from services.experiment import offline
from services.experiment.runner import ExperimentOptions, robot_course
from shared.robot import check_robot_name, gym_env_id


def test_each_robot_runs_its_course():
    assert robot_course("hexapod", "mirrored") == "mirrored"
    assert robot_course("pipe", "default") == "pipe" and robot_course("gym:Acrobot-v1", "default") == "Acrobot-v1"
    assert robot_course("gym:Acrobot-v1", "Acrobot-v1") == "Acrobot-v1"
    with pytest.raises(ValueError, match="the gym:Acrobot-v1 robot runs course 'Acrobot-v1' only, not 'mirrored'"):
        robot_course("gym:Acrobot-v1", "mirrored")
    with pytest.raises(ValueError, match="course"):
        robot_course("hexapod", "nowhere")


def test_robot_names():
    assert check_robot_name("pipe") == "pipe" and check_robot_name("gym:X-v0") == "gym:X-v0"
    for bad in ("gym:", "walker", "", None):
        with pytest.raises(ValueError, match="gym:<env id>"):
            check_robot_name(bad)
    assert gym_env_id("gym:X-v0") == "X-v0" and gym_env_id("hexapod") is None


def test_every_plant_and_teleop_of_a_stack_gets_the_robots_settings():
    assert ExperimentOptions().robot_env() == {"MIMIC_ROBOT_SPEC": "hexapod"}
    options = ExperimentOptions(robot_spec="gym:CartPole-v1", expert="my.py:push", success_return=400)
    assert options.robot_env() == {"MIMIC_ROBOT_SPEC": "gym:CartPole-v1", "MIMIC_EXPERT": "my.py:push",
                                   "MIMIC_SUCCESS_RETURN": "400.0"}


def trial(outcome: str, episode_return: float | None, distance: float | None = None) -> offline.Trial:
    return offline.Trial(policy="bayes", start=None, outcome=outcome, distance=distance, steps=3, true_poses=None,
                         poses=np.zeros((4, 4)), heights=["high"] * 4, modes=[1, 2, 1], episode_return=episode_return)


def test_a_gymnasium_row_counts_its_outcomes_and_its_returns():
    row = offline.summarise_trials([trial("success", 500.0), trial("failure", -100.0), trial("help", 20.0)])
    assert row == {"success": 1, "failure": 1, "help": 1, "timeout": 0, "return_success": 500.0,
                   "return_other": -40.0}
    with pytest.raises(ValueError, match="Gymnasium trial's outcome"):
        offline.summarise_trials([trial("collision", 1.0)])
    hexapod = offline.summarise_trials([trial("goal", None, 5.0)])  # no return: the hexapod's row, as before
    assert hexapod["success"] == 1 and hexapod["distance_success"] == 5.0


def test_the_tables_of_a_gymnasium_robot():
    row = {"success": 7, "failure": 1, "help": 2, "timeout": 0, "return_success": 480.0, "return_other": None}
    text = format_table({"robot_spec": "gym:CartPole-v1", "model_id": "hm-1", "model_demos": ["a"], "seconds": 3,
                         "table": {"bayes": row}})
    assert "Table 1 on gym:CartPole-v1" in text and "failure" in text and "480.0" in text
    assert text.splitlines()[3].split()[:5] == ["bayes", "7", "1", "2", "0"]
    hexapod = format_table({"course": "default", "model_id": "hm-1", "model_demos": ["a"], "seconds": 3,
                            "figures": [], "table": {"knn": {"success": 9, "collision": 1, "help": 0, "timeout": 0,
                                                             "distance_success": 5.25, "distance_failure": None}}})
    assert "Table 1 on 'default'" in hexapod and "collision" in hexapod and "5.25 m" in hexapod
    stress = markdown_table({"robot_spec": "gym:CartPole-v1", "runs": 10, "conditions": {"nominal": {"bayes": row}}})
    assert "| nominal | 7/1/2/0 |" in stress and "success/failure/help/timeout" in stress
    rounds = rounds_table([{"round": 0, "demonstrations": 10, "autonomous_success": 3, "help": 7, "failure": 0,
                            "timeout": 0, "operator_steps": 900, "trials": 10}], gym=True)
    assert "| round | demonstrations | autonomous success | help | failure | operator steps | timeout |" in rounds
    assert "| 0 | 10 | 3/10 | 7 | 0 | 900 | 0 |" in rounds

"""The stress conditions: names, what each changes, the start region they widen, the table they print."""

import numpy as np
import pytest

from services.commands.stress import markdown_table
from services.courses import load_course
from services.experiment import stress
from services.plant.sim import PlantConditions


def test_the_conditions_of_the_issue_each_change_one_thing():
    assert list(stress.CONDITIONS) == ["nominal", "demos3", "mocap5x", "slip2.5x", "wide_start", "occluded",
                                       "dropout20", "sloppy"]
    nominal = stress.CONDITIONS["nominal"]
    assert nominal.plant == PlantConditions() and nominal.demos is None and nominal.expert is None
    assert stress.CONDITIONS["demos3"].demos == 3
    assert stress.CONDITIONS["mocap5x"].plant == PlantConditions(mocap_noise_scale=5.0)
    assert stress.CONDITIONS["slip2.5x"].plant == PlantConditions(slip_scale=2.5)
    assert stress.CONDITIONS["occluded"].plant == PlantConditions(occlude_overhead=True)
    assert stress.CONDITIONS["dropout20"].plant == PlantConditions(dropout=0.2)
    assert stress.CONDITIONS["sloppy"].expert == {"judgement_noise": 0.12, "blunder_rate": 0.12}


def test_wide_start_widens_the_region_on_every_side():
    region = load_course("default").start
    wide = stress.widened(region, stress.WIDE_START)
    assert wide.x == pytest.approx((region.x[0] - 0.1, region.x[1] + 0.1))
    assert wide.y == pytest.approx((region.y[0] - 0.1, region.y[1] + 0.1))
    assert wide.heading == pytest.approx((region.heading[0] - 0.4, region.heading[1] + 0.4))


def test_condition_names_are_checked():
    assert stress.parse_conditions(" nominal, occluded,nominal") == ["nominal", "occluded"]
    for bad in ("", "nominal,fog"):
        with pytest.raises(ValueError, match="subset of"):
            stress.parse_conditions(bad)


def test_the_setup_shares_demonstrations_and_starts_between_conditions():
    course, fitted = load_course("default"), {}
    nominal = stress.setup(course, "nominal", 3, 3, seed=1, fitted=fitted)
    dropout = stress.setup(course, "dropout20", 3, 3, seed=1, fitted=fitted)
    wide = stress.setup(course, "wide_start", 3, 3, seed=1, fitted=fitted)
    assert dropout.policies is nominal.policies and dropout.starts == nominal.starts and len(fitted) == 1
    assert dropout.plant == PlantConditions(dropout=0.2)
    assert wide.starts != nominal.starts
    assert any(not course.start.contains(start) for start in stress.setup(course, "wide_start", 20, 3, 1, fitted=fitted).starts)


def test_the_markdown_table_has_a_row_per_condition():
    row = {"success": 9, "collision": 0, "help": 1, "timeout": 0}
    table = markdown_table({"runs": 10, "conditions": {"nominal": {"bayes": row, "knn": row},
                                                       "occluded": {"bayes": row, "knn": row}}})
    assert "| condition | bayes | knn |" in table and "| occluded | 9/0/1/0 | 9/0/1/0 |" in table


def test_progress_names_each_fit_before_it_and_each_cell_after_it():
    """``mimic stress`` was silent for its first minute or so: the fit, then every cell, said nothing."""
    lines: list[str] = []
    result = stress.run_stress(load_course("default"), ["nominal", "occluded"], runs=1, demos=2, seed=1,
                               policies=("knn",), progress=lines.append)
    assert lines[0] == "nominal: 2 expert demonstrations, then the model and its baselines fitted on them"
    assert lines[1].startswith("cell 1/4: nominal knn: ") and "(success/collision/help/timeout)" in lines[1]
    assert lines[2].startswith("cell 2/4: nominal expert: ")
    assert lines[3].startswith("cell 3/4: occluded knn: ") and len(lines) == 5  # occluded shares nominal's fit
    assert set(result["conditions"]) == {"nominal", "occluded"}
    assert list(result["conditions"]["occluded"]) == ["knn", "expert"]


def test_the_expert_row_drives_the_same_starts_through_the_same_faults():
    """The expert's own success is the yardstick of the policies' under a condition (issue #32): same starts,
    same plant faults, and under dropout it acts on the last pose it had instead of raising."""
    course, fitted = load_course("default"), {}
    dropout = stress.setup(course, "dropout20", 3, 2, seed=1, fitted=fitted)
    trials = stress.expert_trials(course, dropout, seed=1)
    assert [t.policy for t in trials] == ["expert"] * 3 and [t.start for t in trials] == dropout.starts
    assert any(np.isnan(t.poses).any() for t in trials)  # it drove on through dropped measurements
    assert all(t.outcome in ("goal", "collision", "help", "timeout") for t in trials)
    again = stress.expert_trials(course, dropout, seed=1)
    assert [(t.outcome, t.steps) for t in again] == [(t.outcome, t.steps) for t in trials]
    nominal = stress.setup(course, "nominal", 3, 2, seed=1, fitted=fitted)
    clean = stress.expert_trials(course, nominal, seed=1)
    assert not any(np.isnan(t.poses).any() for t in clean)
    sloppy = stress.setup(course, "sloppy", 1, 2, seed=1, fitted=fitted)
    assert sloppy.expert == stress.SLOPPY_EXPERT


def test_the_validation_names_the_cells_that_miss_the_targets_of_issue_32():
    from bench import failsafe

    row = lambda success, collision=0: {"success": success, "collision": collision, "help": 10 - success - collision,
                                        "timeout": 0}
    assert failsafe.misses("slip2.5x", row(8), row(10), 10) == []
    assert failsafe.misses("slip2.5x", row(7), row(10), 10) == ["success 7 against the expert's 10"]
    assert failsafe.misses("nominal", row(9), row(10), 10) == []
    assert failsafe.misses("nominal", row(8), row(10), 10) == ["success 8 of 10"]
    assert failsafe.misses("dropout20", row(9, 1), row(10), 10) == ["1 collision(s)"]
    low, high = failsafe.wilson(0, 2000)
    assert low == pytest.approx(0.0, abs=1e-12) and 0.0018 < high < 0.0020  # 0 in 2 000: the rate is below 0.19 % at 95 %
    assert failsafe.wilson(5, 10)[0] == pytest.approx(1 - failsafe.wilson(5, 10)[1])
    assert failsafe.seed_range("9100-9102,9105") == [9100, 9101, 9102, 9105]

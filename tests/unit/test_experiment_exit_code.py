"""``mimic experiment`` and ``mimic evaluate`` exit 1 naming the trials the logger did not record (issue #31): the
table and result.json stand, the missing recordings are not hidden behind an exit code of 0."""

from __future__ import annotations

import pytest

import services.experiment.runner
from services import cli

RESULT = {"course": "default", "model_id": "hm-1", "model_demos": ["d1"], "figures": ["trajectories.png"],
          "seconds": 1.0, "table": {"bayes": {"success": 2, "collision": 0, "help": 0, "timeout": 0,
                                              "distance_success": 0.1, "distance_failure": None}},
          "recordings": {"bayes": ["a.mcap", None]}}


@pytest.mark.parametrize("argv, runner", [(["experiment"], "run_experiment"),
                                          (["evaluate", "--model", "hm-1"], "run_evaluation")])
@pytest.mark.parametrize("missing", [[], ["bayes trial 2"]])
def test_a_trial_not_recorded_makes_the_command_exit_1_and_name_it(argv, runner, missing, monkeypatch, capsys,
                                                                     tmp_path):
    monkeypatch.setattr(services.experiment.runner, runner, lambda options: {**RESULT, "missing_recordings": missing})
    code = cli.main([*argv, "--data", str(tmp_path), "--runs", "2", "--policies", "bayes"])
    out, err = capsys.readouterr()
    assert "Table 1 on 'default'" in out  # the results are printed either way
    if missing:
        assert code == 1
        assert f"mimic {argv[0]}: not recorded: bayes trial 2 (the logger lost them" in err
    else:
        assert code == 0 and "not recorded" not in err

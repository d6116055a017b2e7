"""The sweep's grid, keys, store, intervals and summaries, and its serial run against ``mimic stress``'s trials."""

import argparse
import dataclasses
import json

import msgpack
import pytest

from services.commands import sweep as command
from services.experiment import stress, sweep

#: one fit unit (dropout20 keeps the nominal demonstrations), 12 trials: two policies and the expert's row
GRID = sweep.Grid(courses=("default",), conditions=("nominal", "dropout20"), seeds=(3,),
                  policies=("bayes", "bc", "expert"), demos=(3,), runs=2)


def test_wilson_intervals_match_the_closed_form():
    low, high = sweep.wilson_interval(0, 10)
    assert low == 0.0 and high == pytest.approx(sweep.Z_95 ** 2 / (10 + sweep.Z_95 ** 2))
    assert sweep.wilson_interval(5, 10) == pytest.approx((0.2366, 0.7634), abs=1e-4)
    assert sweep.wilson_interval(12, 2250) == pytest.approx((0.003054, 0.009299), abs=1e-5)
    assert sweep.wilson_interval(0, 0) == (0.0, 1.0)
    with pytest.raises(ValueError, match="0 <= k <= n"):
        sweep.wilson_interval(3, 2)


@pytest.mark.parametrize("change, message", [
    ({"conditions": ("nominal", "fog")}, "unknown \\['fog'\\]"),
    ({"policies": ("bayes", "expert2")}, "unknown \\['expert2'\\]"),
    ({"robots": ("pipe",)}, "unknown \\['pipe'\\]"),
    ({"seeds": ()}, "non-empty"),
    ({"seeds": (1, 1)}, "without repeats"),
    ({"demos": (0,)}, "positive"),
    ({"runs": 0}, "positive"),
])
def test_a_bad_grid_is_refused_naming_what_is_wrong(change, message):
    with pytest.raises(ValueError, match=message):
        dataclasses.replace(GRID, **change)


def test_a_grid_travels_as_json_and_counts_its_trials():
    assert sweep.Grid.from_dict(json.loads(json.dumps(GRID.to_dict()))) == GRID
    assert GRID.size == 12 == len(sweep.trial_specs(GRID, {"default": "d"}, "v"))


def test_a_trial_key_changes_with_every_input_and_the_code_version_only():
    spec = sweep.TrialSpec("hexapod", "default", "abc", "nominal", "bayes", 10, 3, 0, "0.1.0+x")
    assert spec.key == sweep.TrialSpec(**dataclasses.asdict(spec)).key
    changes = {"course": "long", "course_digest": "abd", "condition": "occluded", "policy": "knn", "demos": 3,
               "seed": 4, "trial": 1, "code_version": "0.1.0+y"}
    keys = {dataclasses.replace(spec, **{name: value}).key for name, value in changes.items()}
    assert len(keys) == len(changes) and spec.key not in keys


def test_the_code_version_names_the_package_and_hashes_the_trial_sources():
    version = sweep.code_version()
    assert version.startswith("0.") and "+" in version and version == sweep.code_version()


def test_conditions_that_keep_the_nominal_demonstrations_share_a_fit_unit():
    grid = dataclasses.replace(GRID, conditions=tuple(stress.CONDITIONS), demos=(10, 3))
    specs = sweep.trial_specs(grid, {"default": "d"}, "v")
    units = {}
    for spec in specs:
        units.setdefault(spec.unit, set()).add(spec.condition)
    nominal = ["dropout20", "mocap5x", "nominal", "occluded", "slip2.5x", "wide_start"]
    assert sorted(sorted(units[unit]) for unit in units if unit[4] == 10) == [["demos3"], nominal, ["sloppy"]]
    assert sorted(sorted(units[unit]) for unit in units if unit[4] == 3) == [sorted(nominal + ["demos3"]), ["sloppy"]]


def test_the_store_writes_whole_records_and_ignores_partial_ones(tmp_path):
    store = sweep.TrialStore(tmp_path)
    store.put({"key": "k1", "outcome": "goal"})
    (store.trials / ".k2.json.77.partial").write_text('{"key": "k2", "outc')  # a crash mid-write
    assert store.keys() == {"k1"} and store.get("k1") == {"key": "k1", "outcome": "goal"}
    assert store.get("k2") is None and not list(store.trials.glob("*.partial"))[0].name.endswith(".json")


@pytest.fixture(scope="module")
def serial_sweep(tmp_path_factory):
    folder, fits = tmp_path_factory.mktemp("sweep"), {}
    return folder, sweep.run_sweep(GRID, folder, fits=fits), fits


def test_a_serial_sweep_runs_the_trials_of_mimic_stress(serial_sweep, course):
    folder, result, _ = serial_sweep
    rows = {(row["condition"], row["policy"], row["trial"]): row for row in sweep.grid_rows(folder)[2]}
    fitted = {}
    for name in GRID.conditions:
        ready = stress.setup(course, name, GRID.runs, 3, 3, fitted=fitted)
        found = stress.condition_trials(course, ready, 3, ("bayes", "bc"))
        found["expert"] = stress.expert_trials(course, ready, 3)
        for kind, trials in found.items():
            for i, trial in enumerate(trials):
                row = rows[(name, kind, i)]
                assert (row["outcome"], row["steps"], row["distance"]) == (trial.outcome, trial.steps,
                                                                          round(trial.distance, 4))
                assert (row["start_x"], row["start_y"], row["start_heading"]) == trial.start
    assert result["ran"] == result["trials"] == result["expected"] == 12
    assert {row["help_reason"] for row in rows.values() if row["outcome"] != "help"} == {""}
    assert all((row["decision_ms_mean"] is None) == (row["policy"] == "expert") for row in rows.values())
    assert all(row["decision_ms_mean"] > 0 for row in rows.values() if row["policy"] != "expert")


def test_a_serial_sweep_writes_its_table_and_summary(serial_sweep):
    folder, result, _ = serial_sweep
    lines = (folder / "trials.csv").read_text().splitlines()
    assert lines[0].split(",") == list(sweep.ROW_FIELDS) and len(lines) == 13
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["cells"] == result["cells"] and len(result["cells"]) == 6
    for cell in result["cells"]:
        assert cell["trials"] == 2 == cell["success"] + cell["failure"] + cell["help"] + cell["timeout"]
        assert cell["failure_ci"] == [round(v, 4) for v in sweep.wilson_interval(cell["failure"], 2)]
    assert sum(group["trials"] for group in summary["pooled"]) == 12


def test_a_sweep_run_again_runs_only_the_missing_trials(serial_sweep):
    folder, result, fits = serial_sweep  # the fit is reused: the test above checks it against stress.setup's
    before = {row["key"]: row for row in sweep.grid_rows(folder)[2]}
    lost = sorted(before)[:3]
    for key in lost:
        (folder / "trials" / f"{key}.json").unlink()
    again = sweep.run_sweep(GRID, folder, fits=fits)
    after = {row["key"]: row for row in sweep.grid_rows(folder)[2]}
    assert again["ran"] == 3 and again["cells"] == result["cells"] and after.keys() == before.keys()
    for key in lost:
        assert {k: v for k, v in after[key].items() if k not in ("seconds", "decision_ms_mean", "decision_ms_max")} \
            == {k: v for k, v in before[key].items() if k not in ("seconds", "decision_ms_mean", "decision_ms_max")}
    assert sweep.run_sweep(GRID, folder, fits=fits)["ran"] == 0


def test_a_rerun_takes_the_fit_kept_in_the_folder_and_refuses_a_foreign_one(serial_sweep, monkeypatch):
    folder, _, _ = serial_sweep
    [kept] = (folder / "fits").glob("*.msgpack")
    (folder / "trials" / f"{sorted(sweep.TrialStore(folder).keys())[0]}.json").unlink()

    def refuse(*args):
        raise AssertionError("refitted a unit whose fit is kept")

    monkeypatch.setattr(sweep, "fit_unit", refuse)
    assert sweep.run_sweep(GRID, folder)["ran"] == 1
    blob = kept.read_bytes()
    kept.write_bytes(msgpack.packb({"format": "something else"}))
    (folder / "trials" / f"{sorted(sweep.TrialStore(folder).keys())[0]}.json").unlink()
    with pytest.raises(ValueError, match="no mimic.sweep-fit v1 file"):
        sweep.run_sweep(GRID, folder)
    kept.write_bytes(blob)
    assert sweep.run_sweep(GRID, folder)["ran"] == 1


def test_summarize_reads_a_running_sweep_and_refuses_a_folder_without_one(serial_sweep, tmp_path):
    folder, _, _ = serial_sweep
    bigger = dataclasses.replace(GRID, runs=3)
    sweep.write_manifest(folder, bigger, sweep.course_digests(bigger.courses), sweep.code_version())
    summary = sweep.summarize(folder)
    assert summary["trials"] == 12 and summary["expected"] == 18  # the first two trials of each cell are done
    table = command.format_table(summary)
    assert "12 of 18 trials done" in table and "| dropout20 | bc |" in table and "| nominal | expert |" in table
    sweep.write_manifest(folder, GRID, sweep.course_digests(GRID.courses), sweep.code_version())
    with pytest.raises(ValueError, match="holds no sweep"):
        sweep.summarize(tmp_path)


@pytest.mark.parametrize("text, seeds", [("900-904", (900, 901, 902, 903, 904)), ("7", (7,)), ("1-2,9", (1, 2, 9))])
def test_seeds_are_ranges_or_lists(text, seeds):
    assert command.seed_range(text) == seeds


@pytest.mark.parametrize("text", ["5-3", "a-b", "1,1", "", "1-2,2"])
def test_bad_seeds_are_refused(text):
    with pytest.raises(argparse.ArgumentTypeError, match="seeds"):
        command.seed_range(text)


def test_the_command_takes_course_files_and_refuses_a_bad_scheduler(tmp_path):
    parser = argparse.ArgumentParser()
    command.add_arguments(parser)
    args = parser.parse_args(["--courses", "default,tests/data/courses/west.toml", "--seeds", "1-2", "--serial"])
    assert args.courses[0] == "default" and args.courses[1].endswith("/tests/data/courses/west.toml")
    assert args.seeds == (1, 2) and args.serial and args.policies == ("bayes", "knn", "gmm", "bc", "expert")
    with pytest.raises(argparse.ArgumentTypeError, match="tcp://HOST:8786"):
        command.scheduler_address("localhost:8786")

"""Training presets and the one mapping from a request to the model's parameters (shared/training.py), and that
the model blob and the trainer's record hold exactly those parameters."""

import inspect
import math
from types import SimpleNamespace

import msgpack
import pytest

from services.courses import load_course
from services.experiment import offline
from services.trainer import jobs
from services.trainer.schemas import ModelParams, TrainingJobCreate
from shared import gait, robot, training
from shared.models import PARAM_NAMES, HybridModel, decode_params

HEXAPOD = {
    "bandwidth": [0.04, 0.04, 0.07],
    "nu": 1.0,
    "solver": "auto",
    "periodic": [{"dim": 2, "low": -math.pi, "high": math.pi}],
    "mode_pooling": 1.0,
    "mode_density": "kernel",
    "initial_mode": gait.HS,
    "state_moves": "displacement",
}


def test_the_default_preset_is_the_hexapod_one():
    assert training.DEFAULT_PRESET == "hexapod"
    assert training.resolve_params() == training.resolve_params({}) == training.preset_params("hexapod") == HEXAPOD
    assert list(training.resolve_params()) == list(PARAM_NAMES)


def test_the_paper_preset_is_the_estimators_constructor_defaults():
    defaults = {name: p.default for name, p in inspect.signature(HybridModel.__init__).parameters.items()
                if name != "self"}
    assert decode_params(training.preset_params("paper")) == defaults == HybridModel().get_params()
    assert training.resolve_params(preset="paper") == {"bandwidth": 0.05, "nu": 0.01, "solver": "auto",
                                                       "periodic": [], "mode_pooling": 0.0, "mode_density": "lp",
                                                       "initial_mode": None, "state_moves": "absolute"}


def test_overrides_replace_the_presets_values_and_come_out_canonical():
    assert training.resolve_params({"nu": 0.5}) == {**HEXAPOD, "nu": 0.5}
    assert training.resolve_params({"nu": 1, "bandwidth": (0.1, 0.1, 0.2)}, preset="paper") == {
        **training.preset_params("paper"), "nu": 1.0, "bandwidth": [0.1, 0.1, 0.2]}
    unknown_start = training.resolve_params({"initial_mode": None, "periodic": []})  # explicit values, not "unset"
    assert unknown_start["initial_mode"] is None and unknown_start["periodic"] == []
    assert type(training.resolve_params({"nu": 1})["nu"]) is float


def test_presets_are_handed_out_as_copies():
    params = training.preset_params("hexapod")
    params["bandwidth"].append(9.0)
    params["periodic"].clear()
    assert training.preset_params("hexapod") == HEXAPOD


@pytest.mark.parametrize(
    "overrides, preset, message",
    [
        ({"epochs": 3}, None, r"unknown training parameter\(s\) \['epochs'\]; expected some of \['bandwidth'"),
        ({}, "fast", r"unknown training preset 'fast'; expected one of \('hexapod', 'paper'\)"),
        ({"nu": 2}, None, r"nu must be a number in \(0, 1\], got 2"),
        ({"mode_pooling": -0.1}, None, r"mode_pooling must be a number in \[0, 1\], got -0.1"),
        ({"mode_density": "parzen"}, None, "mode_density must be one of"),
        ({"solver": "simplex"}, None, "solver must be one of"),
        ({"bandwidth": -1.0}, None, "bandwidth must be a positive number"),
        ({"bandwidth": 7.0}, None, "bandwidth 7.0 of periodic dimension 2 exceeds its period 6.28"),
        ({"initial_mode": "HS"}, None, "initial_mode must be None or a mode code"),
        ({"periodic": {2: (0.0, 1.0)}}, None, "periodic must be a list"),
        ({"periodic": [{"dim": 2, "low": 1.0, "high": 0.0}]}, None, "periodic dimension 2 needs finite bounds"),
        ([("nu", 0.5)], None, "training overrides must be a mapping"),
    ],
)
def test_bad_requests_say_which_key_or_value_is_wrong(overrides, preset, message):
    with pytest.raises(ValueError, match=message):
        training.resolve_params(overrides, preset=preset)


def test_build_model_gives_the_unfitted_estimator_with_those_parameters():
    params = training.resolve_params({"nu": 0.5})
    model = training.build_model(params)
    assert isinstance(model, HybridModel) and not hasattr(model, "modes_")
    assert model.get_params() == {**decode_params(params), "periodic": {2: (-math.pi, math.pi)}}
    with pytest.raises(ValueError, match=r"missing \['initial_mode'\]"):
        training.build_model({k: v for k, v in params.items() if k != "initial_mode"})


def test_the_trainers_schemas_carry_exactly_the_models_parameters():
    assert set(TrainingJobCreate.model_fields) == {"demos", "preset", "parent", "course", "robot_spec", *PARAM_NAMES}
    assert list(ModelParams.model_fields) == list(PARAM_NAMES)
    assert TrainingJobCreate().params() == HEXAPOD
    assert TrainingJobCreate(preset="paper").params() == training.preset_params("paper")
    assert TrainingJobCreate(nu=0.5, periodic=[]).overrides() == {"nu": 0.5, "periodic": []}


def test_the_blob_and_the_record_hold_the_same_parameters(monkeypatch):
    """The worker fits the bundle from the request's parameters; its model blob's "hyper" section, the bundle's
    params and the trainer's record all equal what the request resolved to."""
    pairs = offline.expert_demonstrations(load_course("default"), n=2, seed=0).pairs
    recordings = {f"demo-{i}": SimpleNamespace(id=f"demo-{i}", demonstration=SimpleNamespace(Z=Z, C=C),
                                                   training=SimpleNamespace(Z=Z, C=C), kind="demonstration", problem=None,
                                                   robot_spec=robot.HEXAPOD)
                  for i, (Z, C) in enumerate(pairs)}
    monkeypatch.setattr(jobs, "read_recording", recordings.__getitem__)  # the worker's only file access
    request = TrainingJobCreate(nu=0.5, mode_density="lp")
    expected = {**HEXAPOD, "nu": 0.5, "mode_density": "lp"}
    assert request.params() == expected

    result = jobs.fit_model_bundle("job-1", [(demo_id, demo_id) for demo_id in recordings], request.params(), {})
    job = jobs.Job(id="job-1", request=request, params=request.params(), demo_ids=list(recordings),
                   demo_paths=list(recordings))
    record = jobs.model_record(job, result, "hm-1")
    hyper = msgpack.unpackb(msgpack.unpackb(result.blob)["model"])["hyper"]
    assert hyper == result.params == record.params.model_dump() == expected
    assert record.preset == "hexapod" and record.demos == list(recordings)
    assert record.schema_name == "mimic.model-bundle/v3" and record.blob_bytes == len(result.blob)


class _Writes(dict):
    """A progress dict that keeps every value written to it."""

    def __init__(self):
        super().__init__()
        self.history: list[tuple] = []

    def __setitem__(self, key, value):
        self.history.append(value[1:])
        super().__setitem__(key, value)


def test_a_job_reports_each_recording_read_each_density_fitted_and_each_later_stage(monkeypatch):
    """Progress used to go from 0/0 to every density at once: the densities take a fraction of a second and the
    GMM baseline most of the fit, which nothing named."""
    pairs = offline.expert_demonstrations(load_course("default"), n=2, seed=0).pairs
    recordings = {f"demo-{i}": SimpleNamespace(id=f"demo-{i}", demonstration=SimpleNamespace(Z=Z, C=C),
                                               training=SimpleNamespace(Z=Z, C=C), kind="demonstration", problem=None,
                                                   robot_spec=robot.HEXAPOD)
                  for i, (Z, C) in enumerate(pairs)}
    monkeypatch.setattr(jobs, "read_recording", recordings.__getitem__)
    progress = _Writes()
    jobs.fit_model_bundle("job-1", [(demo_id, demo_id) for demo_id in recordings], training.resolve_params(), progress)
    history = progress.history
    assert history[:3] == [(0, 2, jobs.READING), (1, 2, jobs.READING), (2, 2, jobs.READING)]
    densities = [(done, total) for done, total, stage in history if stage == "model densities" and total]
    total = densities[-1][1]
    assert total > 2 and densities == [(done, total) for done in range(1, total + 1)]
    later = [stage for _, _, stage in history[history.index((total, total, "model densities")) + 1:]]
    assert later == ["coverage", "knn baseline", "gmm baseline", "bc baseline"]
    assert history[-1] == (total, total, "bc baseline")

"""The trainer's choice of demonstrations by robot (services/trainer/routes/training_jobs.py): a model learns one
robot, as it learns one course; a mix is a 409 naming the robots."""

from pathlib import Path
from types import SimpleNamespace

import pytest
from fastapi import HTTPException

from services.trainer.routes.training_jobs import _select_demos
from services.trainer.schemas import DemoPublic, TrainingJobCreate


def _demo(demo_id: str, robot_spec: str, seed: int) -> DemoPublic:
    return DemoPublic(id=demo_id, robot="r1", robot_spec=robot_spec, episode=f"e-{seed}", course="default", seed=seed,
                      outcome="goal", complete=True, steps=20, kind="demonstration", operator_steps=20,
                      takeover_seq=None, model_id="", start=None, digest=demo_id, usable=True, unusable_reason=None)


@pytest.fixture
def resources():
    demos = [_demo("h1", "hexapod", 1), _demo("h2", "hexapod", 2), _demo("p1", "pipe", 3), _demo("p2", "pipe", 4),
             _demo("h3", "hexapod", 5)]
    catalog = SimpleNamespace(scan=lambda: {d.id: (Path(f"/demos/{d.id}.mcap"), d) for d in demos})
    return SimpleNamespace(catalog=catalog)


def test_the_newest_usable_demonstrations_robot_is_taken_by_default(resources):
    selection = _select_demos(TrainingJobCreate(), resources)
    assert selection.robot_spec == "hexapod" and [d for d, _ in selection.demos] == ["h1", "h2", "h3"]


def test_a_request_naming_the_robot_fits_its_demonstrations_only(resources):
    selection = _select_demos(TrainingJobCreate(robot_spec="pipe", bandwidth=[0.01]), resources)
    assert selection.robot_spec == "pipe" and [d for d, _ in selection.demos] == ["p1", "p2"]
    with pytest.raises(HTTPException) as refused:
        _select_demos(TrainingJobCreate(robot_spec="crab"), resources)
    assert refused.value.status_code == 409
    assert "no usable demonstration of robot 'crab'" in refused.value.detail
    assert "'hexapod' (3), 'pipe' (2)" in refused.value.detail


def test_demonstrations_of_several_robots_are_a_409_naming_them(resources):
    with pytest.raises(HTTPException) as mixed:
        _select_demos(TrainingJobCreate(demos=["h1", "p1", "p2"]), resources)
    assert mixed.value.status_code == 409
    assert "several robots: 'hexapod' (1), 'pipe' (2)" in mixed.value.detail
    with pytest.raises(HTTPException) as named:
        _select_demos(TrainingJobCreate(demos=["h1", "h2"], robot_spec="pipe", bandwidth=[0.01]), resources)
    assert named.value.status_code == 409 and "the request names robot 'pipe'" in named.value.detail
    assert _select_demos(TrainingJobCreate(demos=["p2", "p1"], robot_spec="pipe", bandwidth=[0.01]),
                         resources).robot_spec == "pipe"


def test_a_request_whose_parameters_do_not_fit_a_shipped_robot_is_refused_at_once():
    with pytest.raises(ValueError, match="bandwidth"):
        TrainingJobCreate(robot_spec="pipe", bandwidth=[0.04, 0.04, 0.07])

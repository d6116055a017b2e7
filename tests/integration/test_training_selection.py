"""What a training job fits (issue #26): one course, distinct demonstrations, a coverage threshold that is not 0;
the job and the model record say which course, which robots and what was left out."""

from __future__ import annotations

import numpy as np
import pytest
from fastapi.testclient import TestClient

from services.trainer.app import create_app
from services.trainer.settings import TrainerSettings
from shared.bundle import ModelBundle

from ._trainer_fixtures import synthetic_demo, write_demo
from .conftest import wait_for

pytestmark = pytest.mark.slow  # each test fits models through the trainer's worker pool


def _finished(client, location: str, timeout: float = 120.0) -> dict:
    return wait_for(lambda: (job := client.get(location).json())["status"] in ("succeeded", "failed") and job,
                    timeout, f"job {location} to finish")


@pytest.fixture
def client_on(tmp_path):
    def open_client():
        return TestClient(create_app(TrainerSettings(data_dir=tmp_path, zenoh_connect="")))
    return open_client


def test_duplicates_are_left_out_and_named_and_the_threshold_is_not_zero(tmp_path, client_on):
    rng = np.random.default_rng(3)
    runs = [synthetic_demo(rng) for _ in range(3)]
    ids = [write_demo(tmp_path, *run, episode=i, seed=i) for i, run in enumerate(runs)]
    copies = [write_demo(tmp_path, *runs[0], episode=10 + i, seed=0) for i in range(2)]  # seed 0 recorded again
    same_seed = write_demo(tmp_path, *synthetic_demo(rng), episode=20, seed=1)  # another episode of seed 1
    with client_on() as client:
        response = client.post("/v1/training-jobs", json={})
        assert response.status_code == 202, response.text
        accepted = response.json()
        assert accepted["demos"] == ids and accepted["course"] == "synthetic"
        twins = {copy: f"identical to {ids[0]} (the same training sequence)" for copy in copies}
        assert accepted["dropped"] == {**twins, same_seed: f"course 'synthetic' seed 1 repeats {ids[1]}"}
        job = _finished(client, response.headers["location"])
        assert job["status"] == "succeeded", job["error"]
        assert job["dropped"] == accepted["dropped"]
        model = client.get(f"/v1/models/{job['model_id']}").json()
        assert model["demos"] == ids and model["n_demonstrations"] == 3
        assert model["course"] == "synthetic" and model["robots"] == ["hex1"] and model["dropped"] == job["dropped"]
        bundle = ModelBundle.from_bytes(client.get(f"/v1/models/{job['model_id']}/blob").content)
        assert bundle.coverage.threshold_ > 0
        listed = {d["id"]: d for d in client.get("/v1/demos").json()["data"]}
        assert listed[copies[0]]["digest"] == listed[ids[0]]["digest"] != listed[ids[1]]["digest"]


def test_one_course_per_model_the_newest_by_default_and_a_mix_is_refused(tmp_path, client_on):
    rng = np.random.default_rng(4)
    west = [write_demo(tmp_path, *synthetic_demo(rng), episode=i, seed=i, course="/courses/west.toml")
            for i in range(3)]
    default = [write_demo(tmp_path, *synthetic_demo(rng), episode=10 + i, seed=i, course="default") for i in range(2)]
    with client_on() as client:
        newest = client.post("/v1/training-jobs", json={}).json()
        assert newest["course"] == "default" and newest["demos"] == default and newest["dropped"] == {}
        named = client.post("/v1/training-jobs", json={"course": "/courses/west.toml"}).json()
        assert named["course"] == "/courses/west.toml" and named["demos"] == west
        mixed = client.post("/v1/training-jobs", json={"demos": [west[0], default[0]]})
        assert mixed.status_code == 409
        assert "several courses" in mixed.text
        assert "'/courses/west.toml' (1)" in mixed.text and "'default' (1)" in mixed.text
        other = client.post("/v1/training-jobs", json={"demos": west, "course": "default"})
        assert other.status_code == 409 and "the request names course 'default'" in other.text
        unknown = client.post("/v1/training-jobs", json={"course": "mirrored"})
        assert unknown.status_code == 409 and "'/courses/west.toml' (3)" in unknown.text
        job = _finished(client, f"/v1/training-jobs/{named['id']}")
        assert job["status"] == "succeeded", job["error"]
        assert client.get(f"/v1/models/{job['model_id']}").json()["course"] == "/courses/west.toml"


def test_a_model_whose_coverage_threshold_would_be_zero_is_refused_with_the_reason(tmp_path, client_on):
    Z, C = synthetic_demo(np.random.default_rng(5))
    moved = Z.copy()
    moved[:2, 1] += 0.3  # differs only in its first poses, which the threshold does not hold out
    write_demo(tmp_path, Z, C, episode=0, seed=0)
    write_demo(tmp_path, moved, C, episode=1, seed=1)
    with client_on() as client:
        response = client.post("/v1/training-jobs", json={})
        assert response.status_code == 202, response.text
        job = _finished(client, response.headers["location"])
        assert job["status"] == "failed" and "coverage threshold is 0" in job["error"], job
        assert client.get("/v1/models").json()["count"] == 0

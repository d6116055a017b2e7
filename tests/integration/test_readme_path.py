"""The README's own path (issue #26), run as a new user runs it: the main job, then `mimic up --teleop`,
`mimic record` twice, `POST /v1/training-jobs {}` with the token `mimic up` made, poll, `mimic evaluate`. Before,
`mimic record` started at seed 0 every time, so the data folder held copies of the main job's demonstrations; the
model trained on them had a coverage threshold of 0 and its Bayesian policy called for help within a few steps."""

from __future__ import annotations

import contextlib
import json
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest

from services.launcher import free_port, interrupt
from services.security.local import SECRETS_SUBDIR

from .conftest import wait_for

pytestmark = pytest.mark.slow  # mimic up, record, train and evaluate as the README shows them

REPO = Path(__file__).resolve().parents[2]
WEST = REPO / "tests" / "data" / "courses" / "west.toml"


def mimic(*args: str, cwd: Path = REPO, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "services.cli", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=cwd)


@contextlib.contextmanager
def mimic_up(data: Path, *extra: str, cwd: Path = REPO):
    """`mimic up --teleop` in the background until the block ends: (endpoint, trainer URL)."""
    endpoint, port = f"tcp/127.0.0.1:{free_port()}", free_port()
    log = data.parent / f"{data.name}-up.log"
    with open(log, "w") as sink:
        process = subprocess.Popen([sys.executable, "-m", "services.cli", "up", "--teleop", "--endpoint", endpoint,
                                    "--trainer-port", str(port), "--foxglove-port", str(free_port()),
                                    "--data", str(data), *extra],
                                   stderr=sink, stdout=sink, text=True, cwd=cwd)
    try:
        wait_for(lambda: "alive on" in log.read_text() or process.poll() is not None, 120, "mimic up")
        assert process.poll() is None, log.read_text()
        yield endpoint, f"http://127.0.0.1:{port}"
    finally:
        interrupt([process], 30)


def record(data: Path, endpoint: str, *extra: str, cwd: Path = REPO) -> subprocess.CompletedProcess:
    return mimic("record", "--data", str(data), "--endpoint", endpoint, "--json", *extra, cwd=cwd)


def train(trainer: str, data: Path, body: dict) -> dict:
    """POST a training job as the README does, poll it until it ends; the finished job."""
    token = (data / SECRETS_SUBDIR / "trainer.token").read_text().strip()
    with httpx.Client(base_url=trainer, timeout=30) as http:
        response = http.post("/v1/training-jobs", json=body, headers={"Authorization": f"Bearer {token}"})
        assert response.status_code == 202, response.text
        location = response.headers["location"]
        return wait_for(lambda: (job := http.get(location).json())["status"] in ("succeeded", "failed") and job,
                        300, "the training job")


def test_record_continues_after_the_recorded_seeds_and_refuses_to_repeat_one(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    first = record(tmp_path, endpoint, "--demos", "2")
    assert first.returncode == 0, first.stderr
    assert [d["seed"] for d in json.loads(first.stdout)["demos"]] == [0, 1]
    second = record(tmp_path, endpoint, "--demos", "2")
    assert second.returncode == 0, second.stderr
    assert [d["seed"] for d in json.loads(second.stdout)["demos"]] == [2, 3]
    assert "continuing from seed 2" in second.stderr
    again = record(tmp_path, endpoint, "--demos", "2", "--seed", "1")
    assert again.returncode == 2
    assert "recorded with seed(s) 1-2 already (recorded: 0-3)" in again.stderr and "from seed 4" in again.stderr
    assert len(list((tmp_path / "demos").rglob("*.mcap"))) == 4


def test_record_a_course_file_on_the_services_mimic_up_started_with_it(tmp_path):
    """`mimic up --course FILE` in one directory, `mimic record --course FILE` naming it from another: the plant
    and the teleop know their course file by its absolute path too; a course file the running plant was not
    started with is refused with what to do."""
    data = tmp_path / "data"
    with mimic_up(data, "--course", "tests/data/courses/west.toml") as (endpoint, _):
        done = record(data, endpoint, "--demos", "1", "--course", "../../" + str(WEST.relative_to(REPO)),
                      cwd=REPO / "tests" / "data")
        assert done.returncode == 0, done.stderr
        [demo] = json.loads(done.stdout)["demos"]
        assert demo["outcome"] == "goal"
        other = record(data, endpoint, "--demos", "1", "--course", str(REPO / "tests" / "data" / "courses" /
                                                                       "south.toml"))
        assert other.returncode == 1 and "mimic up --course" in other.stderr, other.stderr


def test_the_readme_sequence_trains_a_model_on_distinct_demonstrations_that_imitates(tmp_path):
    data, out, clock = tmp_path / "data", tmp_path / "out", time.monotonic()
    main = mimic("experiment", "--demos", "4", "--runs", "3", "--policies", "bayes,knn", "--data", str(data),
                 "--out", str(out / "experiment"), "--json")
    assert main.returncode == 0, main.stderr
    assert "training: " in main.stderr  # the trainer's progress, while it fits
    with mimic_up(data) as (endpoint, trainer):
        for seeds in ([4, 5, 6, 7], [8, 9, 10, 11]):  # the main job recorded seeds 0-3
            done = record(data, endpoint, "--demos", "4")
            assert done.returncode == 0, done.stderr
            assert [d["seed"] for d in json.loads(done.stdout)["demos"]] == seeds
        job = train(trainer, data, {})
        assert job["status"] == "succeeded", job["error"]
        assert job["course"] == "default" and job["dropped"] == {}
        listed = {d["id"]: d for d in httpx.get(f"{trainer}/v1/demos").json()["data"]}
        used = [listed[demo_id] for demo_id in job["demos"]]
        usable = [d for d in listed.values() if d["usable"] and d["robot"] == "hex1"]
        assert len(used) == len(usable) >= 10
        assert len({d["seed"] for d in used}) == len({d["digest"] for d in used}) == len(used)
        model = httpx.get(f"{trainer}/v1/models/{job['model_id']}").json()
        assert model["course"] == "default" and model["robots"] == ["hex1"]
        evaluated = mimic("evaluate", "--model", job["model_id"], "--runs", "3", "--policies", "bayes,knn",
                          "--endpoint", endpoint, "--trainer", trainer, "--data", str(data),
                          "--out", str(out / "evaluate"), "--json")
        assert evaluated.returncode == 0, evaluated.stderr
    table = json.loads(evaluated.stdout)["table"]
    assert table["bayes"]["success"] >= 2 and table["bayes"]["collision"] == 0, table
    print(f"README sequence: {time.monotonic() - clock:.0f} s, table {table}")

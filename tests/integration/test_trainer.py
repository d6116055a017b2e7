"""The trainer's REST contract with its real worker process pool, persistence, and models reaching Zenoh."""

from __future__ import annotations

import json
import shutil
import time
from types import SimpleNamespace

import httpx
import numpy as np
import pytest
import zenoh
from fastapi.testclient import TestClient

from services.recordings import list_recordings
from services.security.signing import ModelSigner, ModelVerifier, generate_key_pair
from services.trainer.app import create_app
from services.trainer.jobs import JobManager
from services.trainer.schemas import TrainingJobCreate
from services.trainer.settings import TrainerSettings
from services.trainer.store import DemoCatalog
from shared import keys, messages, training
from shared.bundle import ModelBundle

from ._trainer_fixtures import (
    CRASH_NU,
    GATED_NU,
    ROUTE,
    free_port,
    gate_path,
    scripted_fit,
    synthetic_demo,
    wait_for_port,
    write_demo,
)
from .conftest import wait_for

BANDWIDTH = [0.05, 0.05, 0.1]


def _settings(data_dir, **overrides) -> TrainerSettings:
    return TrainerSettings(data_dir=data_dir, zenoh_connect="", **overrides)


def _finished(client, location: str, timeout: float = 60.0) -> dict:
    return wait_for(
        lambda: (job := client.get(location).json())["status"] in ("succeeded", "failed") and job,
        timeout,
        f"job {location} to finish",
    )


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """Three successful demonstrations plus one of each kind a default job must skip."""
    data_dir = tmp_path_factory.mktemp("trainer-data")
    rng = np.random.default_rng(0)
    good = [write_demo(data_dir, *synthetic_demo(rng), episode=i) for i in range(3)]
    skipped = {
        "collision": write_demo(data_dir, *synthetic_demo(rng), outcome="collision", episode=10),
        "incomplete": write_demo(data_dir, *synthetic_demo(rng), outcome="incomplete", episode=11),
        "short": write_demo(data_dir, *synthetic_demo(rng, route=[1]), episode=12),
        "timeout": write_demo(data_dir, *synthetic_demo(rng), outcome="timeout", episode=13),
    }
    return data_dir, good, skipped


@pytest.fixture(scope="module")
def client(recorded):
    with TestClient(create_app(_settings(recorded[0]))) as test_client:
        yield test_client


@pytest.fixture(scope="module")
def trained(client):
    """One default job (an empty request: every demonstration usable, the default preset) run to completion:
    (202 response, finished job)."""
    response = client.post("/v1/training-jobs", json={})
    return response, _finished(client, response.headers["location"])


@pytest.mark.slow
def test_job_is_accepted_polled_and_fits_the_successful_demos(trained, recorded, client):
    _, good, skipped = recorded
    response, job = trained
    assert response.status_code == 202
    assert response.headers["location"] == f"/v1/training-jobs/{response.json()['id']}"
    assert response.json()["status"] in ("queued", "running")
    assert job["status"] == "succeeded", job["error"]
    assert job["demos"] == good and not set(skipped.values()) & set(job["demos"])
    assert job["progress"]["done"] == job["progress"]["total"] > 0
    assert job["started"] <= job["finished"]
    assert [j["id"] for j in client.get("/v1/training-jobs").json()["data"]] == [job["id"]]

    model = client.get(f"/v1/models/{job['model_id']}").json()
    assert model["demos"] == good and model["job_id"] == job["id"]
    assert model["modes"] == sorted(set(ROUTE))
    # an empty request is the hexapod preset, whole
    assert model["preset"] == "hexapod" and model["params"] == training.preset_params("hexapod")
    assert model["params"]["periodic"] == [{"dim": 2, "low": -np.pi, "high": np.pi}]
    assert not {"bandwidth", "nu", "periodic", "initial_mode"} & set(model)  # no per-field copies
    assert job["request"]["preset"] == "hexapod" and job["request"]["nu"] is None  # the request as sent
    assert len(model["densities"]) == job["progress"]["total"]
    # every move of the three demos lands in exactly one state density
    state = [d for d in model["densities"] if d["name"].startswith("state/")]
    assert sum(d["n_samples"] for d in state) == 3 * (len(ROUTE) - 1)
    # and every decision, the first one too (the robot stands in HS before it), in one mode density
    mode = [d for d in model["densities"] if d["name"].startswith("mode/")]
    assert sum(d["n_samples"] for d in mode) == 3 * len(ROUTE)
    assert all(1 <= d["components"] <= d["n_samples"] for d in model["densities"])
    assert [m["id"] for m in client.get("/v1/models").json()["data"]] == [model["id"]]


@pytest.mark.slow
def test_blob_is_the_bundle_and_matches_a_local_fit(trained, recorded, client):
    data_dir, good, _ = recorded
    model_id = trained[1]["model_id"]
    response = client.get(f"/v1/models/{model_id}/blob")
    assert response.headers["content-type"] == "application/msgpack"
    record = client.get(f"/v1/models/{model_id}").json()
    served = ModelBundle.from_bytes(response.content)
    assert len(response.content) == record["blob_bytes"] and record["schema_name"] == "mimic.model-bundle/v3"
    assert served.params == record["params"] and served.lineage.demos == tuple(good)

    by_id = {recording.id: recording.demonstration for recording in list_recordings(data_dir)}
    pairs = [(by_id[demo_id].Z, by_id[demo_id].C) for demo_id in good]
    local = training.build_model(training.resolve_params()).fit(pairs)
    X = np.concatenate([Z for Z, _ in pairs])
    assert served.model.modes_.tolist() == local.modes_.tolist()
    np.testing.assert_allclose(served.model.mode.proba(X, 1), local.mode.proba(X, 1), atol=1e-9)
    np.testing.assert_allclose(served.model.state.density(X[1:], X[:-1], 1), local.state.density(X[1:], X[:-1], 1),
                               rtol=1e-9)
    # the baselines travel fitted on the same demonstrations
    assert served.knn.n_samples_ == served.gmm.n_samples_ == len(X)
    np.testing.assert_array_equal(served.knn.predict(X), np.concatenate([C for _, C in pairs]))


@pytest.mark.slow
def test_the_paper_preset_and_overrides_reach_the_record_and_the_bundle(client):
    response = client.post("/v1/training-jobs", json={"preset": "paper"})
    paper = client.get(f"/v1/models/{_finished(client, response.headers['location'])['model_id']}").json()
    assert paper["preset"] == "paper" and paper["params"] == training.preset_params("paper")
    assert paper["params"]["periodic"] == [] and paper["params"]["initial_mode"] is None

    response = client.post("/v1/training-jobs", json={"preset": "paper", "bandwidth": BANDWIDTH, "periodic": None})
    model_id = _finished(client, response.headers["location"])["model_id"]
    record = client.get(f"/v1/models/{model_id}").json()
    assert record["params"] == {**training.preset_params("paper"), "bandwidth": BANDWIDTH}  # null: the preset's
    assert ModelBundle.from_bytes(client.get(f"/v1/models/{model_id}/blob").content).params == record["params"]


@pytest.mark.parametrize(
    "body, status, words",
    [
        ({"nu": 0}, 422, "nu"),
        ({"nu": 1.5}, 422, "nu"),
        ({"nu": "small"}, 422, "nu"),
        ({"bandwidth": -0.1}, 422, "bandwidth"),
        ({"bandwidth": [0.1, 0.1]}, 422, "bandwidth"),
        ({"bandwidth": [0.1, 0.1, 1e30]}, 422, "less than or equal to 100"),
        ({"bandwidth": "scott"}, 422, "bandwidth"),
        ({"solver": "simplex"}, 422, "solver"),
        ({"periodic": [{"dim": 3, "low": 0, "high": 1}]}, 422, "dim"),
        ({"periodic": [{"dim": 2, "low": 1, "high": 0}]}, 422, "must exceed low"),
        ({"periodic": [{"dim": 1, "low": 0, "high": 1e-9}]}, 422, "by at least 0.001"),
        ({"bandwidth": 7.0}, 422, "exceeds its period 6.28"),  # the hexapod preset's θ period
        ({"preset": "fast"}, 422, "preset"),
        ({"periodic": [{"dim": 2, "low": 0, "high": 1}] * 2}, 422, "periodic names dimension 2 twice"),
        ({"preset": None}, 422, "preset"),
        ({"demos": ["no-such-demo"]}, 422, "unknown demonstration ids ['no-such-demo']"),
        ({"demos": ["../../etc/passwd"]}, 422, "demos"),
        ({"epochs": 3}, 422, "epochs"),
        ({"initial_mode": -1}, 422, "initial_mode"),
        ({"mode_pooling": 1.5}, 422, "mode_pooling"),
        ({"mode_density": "knn"}, 422, "mode_density"),
    ],
)
def test_bad_requests_say_what_is_wrong(client, body, status, words):
    response = client.post("/v1/training-jobs", json=body)
    assert response.status_code == status
    assert words in response.text


@pytest.mark.parametrize("raw, field", [(b'{"nu": NaN}', "nu"), (b'{"bandwidth": Infinity}', "bandwidth"),
                                        (b'{"mode_pooling": -Infinity}', "mode_pooling")])
def test_nan_and_infinity_are_422_with_a_json_body(client, raw, field):
    response = client.post("/v1/training-jobs", content=raw, headers={"content-type": "application/json"})
    assert response.status_code == 422
    assert any(field in problem["loc"] for problem in response.json()["detail"])  # valid JSON, naming the field


def test_an_oversize_body_is_413_declared_or_chunked(client):
    big = b'{"demos": [' + b'"d",' * 400_000 + b'"d"]}'
    response = client.post("/v1/training-jobs", content=big, headers={"content-type": "application/json"})
    assert response.status_code == 413 and "request body over" in response.json()["detail"]
    chunked = client.post("/v1/training-jobs", content=iter([big[:600_000], big[600_000:]]),
                          headers={"content-type": "application/json"})
    assert chunked.status_code == 413
    assert client.get("/healthz").status_code == 200


@pytest.mark.slow
def test_the_queue_is_bounded_with_retry_after_and_old_records_expire(recorded):
    data_dir, good, _ = recorded
    found = DemoCatalog(data_dir).scan()
    chosen = [(demo_id, found[demo_id][0]) for demo_id in good]
    gate_path([str(path) for _, path in chosen]).unlink(missing_ok=True)
    settings = _settings(data_dir, max_pending_jobs=2, keep_finished_jobs=2)
    try:
        with TestClient(create_app(settings)) as bounded:
            accepted = [bounded.post("/v1/training-jobs", json={"demos": good, "nu": GATED_NU}) for _ in range(2)]
            assert [r.status_code for r in accepted] == [202, 202]
            refused = bounded.post("/v1/training-jobs", json={"demos": good})
            assert refused.status_code == 429 and refused.headers["Retry-After"].isdigit()
            assert "at most 2" in refused.json()["detail"]
    finally:
        gate_path([str(path) for _, path in chosen]).unlink(missing_ok=True)
    manager = JobManager(1, on_success=lambda job, result: "m-1", fit=scripted_fit, keep_finished=2)
    try:
        jobs = [manager.submit(TrainingJobCreate(nu=CRASH_NU), chosen) for _ in range(4)]
        wait_for(lambda: all(manager.public(j.id) is None or manager.public(j.id).status.value == "failed"
                             for j in jobs), 60, "the jobs to fail")
        assert len(manager.list()) == 2 and manager.public(jobs[-1].id) is not None  # the newest two kept
    finally:
        manager.close()


def test_unusable_demos_conflict(recorded, client, tmp_path):
    _, _, skipped = recorded
    response = client.post("/v1/training-jobs", json={"demos": [skipped["short"], skipped["incomplete"]]})
    assert response.status_code == 409
    assert skipped["short"] in response.text and "1 step(s), fewer than 2" in response.text
    assert "incomplete" in response.text
    # only a collision on record: a default job has nothing to fit
    write_demo(tmp_path, *synthetic_demo(np.random.default_rng(1)), outcome="collision")
    with TestClient(create_app(_settings(tmp_path))) as empty:
        response = empty.post("/v1/training-jobs", json={})
        assert response.status_code == 409
        assert "no usable demonstrations: 1 recorded" in response.text


def test_unknown_job_and_model_are_404(client):
    for path in ("/v1/training-jobs/abc123", "/v1/models/hm-nothing", "/v1/models/hm-nothing/blob"):
        response = client.get(path)
        assert response.status_code == 404
        assert path.split("/")[3] in response.json()["detail"]


@pytest.mark.slow
def test_a_fit_that_fails_fails_its_job_not_the_service(tmp_path):
    three_steps = write_demo(tmp_path, *synthetic_demo(np.random.default_rng(3), route=[1, 1, 3]))
    with TestClient(create_app(_settings(tmp_path))) as client:
        response = client.post("/v1/training-jobs", json={"demos": [three_steps], "bandwidth": "cv"})
        assert response.status_code == 202
        job = _finished(client, response.headers["location"])
        assert job["status"] == "failed" and job["model_id"] is None
        assert "bandwidth='cv' needs at least 4 moves" in job["error"]
        assert client.get("/healthz").json()["status"] == "ok"


@pytest.mark.slow
def test_writes_need_the_token_when_one_is_set(recorded, tmp_path):
    data_dir, good, _ = recorded
    token_file = tmp_path / "trainer.token"
    token_file.write_text("s3cret\n")
    token_file.chmod(0o600)  # the trainer refuses a secret others may read
    settings = _settings(data_dir, model_dir=tmp_path / "models", trainer_token_file=token_file)
    with TestClient(create_app(settings)) as guarded:
        assert guarded.post("/v1/training-jobs", json={}).status_code == 401
        wrong = guarded.post("/v1/training-jobs", json={}, headers={"Authorization": "Bearer guess"})
        assert wrong.status_code == 401 and "MIMIC_TRAINER_TOKEN_FILE" in wrong.text
        assert wrong.headers["www-authenticate"] == "Bearer"
        assert guarded.get("/v1/models").status_code == 200  # reads stay open
        accepted = guarded.post(
            "/v1/training-jobs",
            json={"demos": good[:1], "preset": "paper", "initial_mode": 1},
            headers={"Authorization": "Bearer s3cret"},
        )
        assert accepted.status_code == 202
        job = _finished(guarded, accepted.headers["location"])
        model = guarded.get(f"/v1/models/{job['model_id']}").json()
    # with the mode before the first command known, the first decision counts too: every step is a decision
    assert model["params"] == {**training.preset_params("paper"), "initial_mode": 1} and model["demos"] == good[:1]
    assert sum(d["n_samples"] for d in model["densities"] if d["name"].startswith("mode/")) == len(ROUTE)


@pytest.mark.slow
def test_models_survive_a_restart(trained, recorded, client):
    data_dir, _, _ = recorded
    model_id = trained[1]["model_id"]
    before = client.get(f"/v1/models/{model_id}").json()
    blob = client.get(f"/v1/models/{model_id}/blob").content
    with TestClient(create_app(_settings(data_dir))) as restarted:
        assert restarted.get(f"/v1/models/{model_id}").json() == before
        assert restarted.get(f"/v1/models/{model_id}/blob").content == blob
        assert restarted.get("/v1/training-jobs").json()["count"] == 0  # job records are not persisted


def test_a_store_write_that_fails_leaves_no_orphan_blob(tmp_path, monkeypatch):
    from services.trainer import store as store_module

    store = store_module.ModelStore(tmp_path / "models")
    writes = []

    def full_disk_on_the_record(path, data):
        writes.append(path.name)
        if path.suffix == store_module.META_SUFFIX:
            raise OSError(28, "No space left on device")
        real_write(path, data)

    real_write = store_module._atomic_write
    monkeypatch.setattr(store_module, "_atomic_write", full_disk_on_the_record)
    record = SimpleNamespace(id="hm-full", model_dump_json=lambda indent: "{}")
    record.model_copy = lambda update: record
    with pytest.raises(OSError, match="No space"):
        store.add(record, b"blob")
    assert writes == ["hm-full.msgpack", "hm-full.json"] and list((tmp_path / "models").iterdir()) == []
    assert store.get("hm-full") is None


@pytest.mark.slow
def test_a_worker_crash_fails_the_job_and_the_pool_recovers(recorded):
    data_dir, good, _ = recorded
    found = DemoCatalog(data_dir).scan()
    chosen = [(demo_id, found[demo_id][0]) for demo_id in good]
    registered = []
    manager = JobManager(1, on_success=lambda job, result: registered.append(result) or "m-1", fit=scripted_fit)
    try:
        crashed = manager.submit(TrainingJobCreate(nu=CRASH_NU), chosen)
        queued = manager.submit(TrainingJobCreate(), chosen)  # waiting behind it in the same pool
        wait_for(lambda: manager.public(crashed.id).status.value == "failed", 30, "the crashed job to fail")
        assert "worker process died" in manager.public(crashed.id).error
        wait_for(lambda: manager.public(queued.id).status.value == "succeeded", 30, "the queued job to succeed")
        assert ModelBundle.from_bytes(registered[0].blob).model.modes_.tolist() == sorted(set(ROUTE))
        again = manager.submit(TrainingJobCreate(), chosen[:1])
        wait_for(lambda: manager.public(again.id).status.value == "succeeded", 30, "a later job to succeed")
    finally:
        manager.close()


@pytest.mark.slow
def test_running_jobs_report_progress_and_queued_ones_wait(recorded):
    data_dir, good, _ = recorded
    found = DemoCatalog(data_dir).scan()
    chosen = [(demo_id, found[demo_id][0]) for demo_id in good]
    gate_path([str(path) for _, path in chosen]).unlink(missing_ok=True)
    manager = JobManager(1, on_success=lambda job, result: "m-1", fit=scripted_fit)
    try:
        held = manager.submit(TrainingJobCreate(nu=GATED_NU), chosen)
        behind = manager.submit(TrainingJobCreate(), chosen)
        running = wait_for(lambda: (j := manager.public(held.id)).status.value == "running" and j, 30, "a running job")
        assert running.progress.model_dump() == {"done": 1, "total": 4, "stage": "model densities"} and running.started is not None
        assert manager.public(behind.id).status.value == "queued" and manager.public(behind.id).progress is None
        assert manager.counts() == {"running": 1, "queued": 1}
        gate_path([str(path) for _, path in chosen]).touch()
        for job in (held, behind):
            wait_for(lambda: manager.public(job.id).status.value == "succeeded", 30, "the jobs to succeed")
        done = manager.public(held.id)
        assert done.model_id == "m-1" and done.progress.done == done.progress.total > 4  # the real fit's count
    finally:
        gate_path([str(path) for _, path in chosen]).unlink(missing_ok=True)
        manager.close()


@pytest.mark.slow
def test_model_reaches_zenoh_subscribers_and_late_queriers(stack, bus, tmp_path):
    rng = np.random.default_rng(2)
    for episode in range(2):
        write_demo(tmp_path, *synthetic_demo(rng), episode=episode)
    port = free_port()
    stack.start(["trainer"], args={"trainer": ["--port", str(port), "--log-level", "WARNING"]})
    stack.wait_alive(timeout=30)
    wait_for_port(port)
    base = f"http://127.0.0.1:{port}"

    def train() -> dict:
        response = httpx.post(f"{base}/v1/training-jobs", json={"bandwidth": BANDWIDTH}, timeout=10)
        assert response.status_code == 202
        job = _finished(httpx.Client(base_url=base, timeout=10), response.headers["location"])
        assert job["status"] == "succeeded", job["error"]
        return job

    first = train()
    # a policy that starts after training asks for the latest model
    replies = [r.ok for r in bus.get(keys.LATEST_MODEL_KEY, timeout=5.0) if r.ok is not None]
    assert len(replies) == 1
    announced = messages.decode(replies[0].attachment.to_bytes(), messages.ModelAnnouncement)
    assert announced.model_id == first["model_id"]
    blob = replies[0].payload.to_bytes()
    assert announced.size == len(blob) and blob == httpx.get(f"{base}/v1/models/{first['model_id']}/blob").content
    assert ModelBundle.from_bytes(blob).model.modes_.tolist() == sorted(set(ROUTE))
    assert str(replies[0].encoding) == "application/msgpack;mimic.model-bundle/v3"

    # a live subscriber gets the next model as soon as it is stored
    samples = bus.declare_subscriber(keys.MODELS_PATTERN, zenoh.handlers.FifoChannel(16))
    time.sleep(0.3)  # let the subscription reach the router
    second = train()
    sample = samples.recv()
    assert str(sample.key_expr) == keys.model_key(second["model_id"])
    assert messages.decode(sample.attachment.to_bytes(), messages.ModelAnnouncement).model_id == second["model_id"]
    latest = [r.ok for r in bus.get(keys.LATEST_MODEL_KEY, timeout=5.0) if r.ok is not None]
    assert messages.decode(latest[0].attachment.to_bytes(), messages.ModelAnnouncement).model_id == second["model_id"]
    samples.undeclare()



@pytest.mark.slow
def test_mode_pooling_reaches_the_fitted_model(client):
    response = client.post("/v1/training-jobs", json={"bandwidth": BANDWIDTH, "nu": 0.01, "mode_pooling": 0.5})
    job = _finished(client, response.headers["location"])
    model_id = job["model_id"]
    assert client.get(f"/v1/models/{model_id}").json()["params"]["mode_pooling"] == 0.5
    blob = client.get(f"/v1/models/{model_id}/blob").content
    assert ModelBundle.from_bytes(blob).model.mode.pooling_ == 0.5


@pytest.mark.slow
def test_kernel_mode_density_reaches_the_fitted_model(client):
    response = client.post("/v1/training-jobs", json={"preset": "paper", "bandwidth": BANDWIDTH,
                                                      "mode_density": "kernel"})
    model_id = _finished(client, response.headers["location"])["model_id"]
    public = client.get(f"/v1/models/{model_id}").json()
    assert public["params"]["mode_density"] == "kernel"
    for density in public["densities"]:
        if density["name"].startswith("mode/"):  # every decision pose keeps its kernel, no LP margin
            assert density["components"] == density["n_samples"] and density["sigma"] is None
    model = ModelBundle.from_bytes(client.get(f"/v1/models/{model_id}/blob").content).model
    assert model.mode_density == "kernel"


def test_the_demo_listing_says_which_demos_are_usable_and_why_not(recorded, client):
    _, good, skipped = recorded
    listing = {d["id"]: d for d in client.get("/v1/demos").json()["data"]}
    assert set(listing) == set(good) | set(skipped.values())
    for demo_id in good:
        demo = listing[demo_id]
        assert demo["usable"] and demo["unusable_reason"] is None and demo["outcome"] == "goal"
        assert demo["robot"] == "hex1" and demo["course"] == "synthetic" and len(demo["start"]) == 3
        assert demo["episode"].startswith("synthetic-") and demo["steps"] > 10
    reasons = {name: listing[demo_id]["unusable_reason"] for name, demo_id in skipped.items()}
    assert not any(listing[demo_id]["usable"] for demo_id in skipped.values())
    assert "'collision'" in reasons["collision"] and "'timeout'" in reasons["timeout"]
    assert reasons["incomplete"].startswith("incomplete") and "fewer than 2" in reasons["short"]


# ---------------------------------------------------------------------------------------------- the signed store


@pytest.fixture(scope="module")
def signed_store(recorded, tmp_path_factory):
    """Settings of a trainer that signs its models (key and token files), and its two models, fitted in turn."""
    folder = tmp_path_factory.mktemp("signed-trainer")
    private, public = generate_key_pair()
    (folder / "model-signing.key").write_bytes(private)
    (folder / "model-verify.pub").write_bytes(public)
    (folder / "trainer.token").write_text("s3cret\n")
    for secret in ("model-signing.key", "trainer.token"):
        (folder / secret).chmod(0o600)  # the trainer refuses a secret others may read
    settings = _settings(recorded[0], model_dir=folder / "models", model_signing_key_file=folder / "model-signing.key",
                         trainer_token_file=folder / "trainer.token")
    with TestClient(create_app(settings)) as signed:
        ids = []
        for nu in (0.1, 0.2):
            accepted = signed.post("/v1/training-jobs", json={"nu": nu}, headers={"Authorization": "Bearer s3cret"})
            job = _finished(signed, accepted.headers["location"])
            assert job["status"] == "succeeded", job["error"]
            ids.append(job["model_id"])
    return SimpleNamespace(settings=settings, folder=folder, models=folder / "models", ids=ids,
                           verifier=ModelVerifier(public))


def _drop(models, model_id: str, record: dict, blob: bytes) -> None:
    (models / f"{model_id}.msgpack").write_bytes(blob)
    (models / f"{model_id}.json").write_text(json.dumps(dict(record, id=model_id)))


@pytest.mark.slow
def test_the_trainer_signs_at_fit_time_and_serves_nothing_it_did_not_sign(signed_store):
    models, (first, second) = signed_store.models, signed_store.ids
    stored = (models / f"{second}.msgpack").read_bytes()
    opened = signed_store.verifier.open(second, stored)  # what is on disk is the envelope signed when the fit ended
    record = json.loads((models / f"{second}.json").read_text())
    assert opened.sequence == record["sequence"] and ModelBundle.from_bytes(opened.bundle).model.modes_.tolist()
    bare = opened.bundle
    _drop(models, "hm-dropped-unsigned", record, bare)  # a bundle and record dropped in: never signed by it
    _drop(models, "hm-dropped-foreign", record, ModelSigner(generate_key_pair()[0]).sign("hm-dropped-foreign", bare,
                                                                                         sequence=2**60))
    _drop(models, "hm-dropped-replayed", record, stored)  # a genuine envelope under another id
    try:
        with TestClient(create_app(signed_store.settings)) as restarted:
            listing = restarted.get("/v1/models").json()
            assert [m["id"] for m in listing["data"]] == [first, second]
            refused = {r["id"]: r["reason"] for r in listing["refused"]}
            assert set(refused) == {"hm-dropped-unsigned", "hm-dropped-foreign", "hm-dropped-replayed"}
            assert "unsigned" in refused["hm-dropped-unsigned"]
            assert "not the trusted" in refused["hm-dropped-foreign"]
            assert "signed for model" in refused["hm-dropped-replayed"]
            assert {r["id"] for r in restarted.get("/healthz").json()["refused"]} == set(refused)
            blob = restarted.get("/v1/models/hm-dropped-foreign/blob")
            assert blob.status_code == 409 and "refused" in blob.json()["detail"]
            resources = restarted.app.state.resources
            latest, envelope = resources.store.latest_envelope()  # what the trainer publishes as latest
            assert latest.id == second and envelope == stored
    finally:
        for name in ("hm-dropped-unsigned", "hm-dropped-foreign", "hm-dropped-replayed"):
            for suffix in (".msgpack", ".json"):
                (models / f"{name}{suffix}").unlink(missing_ok=True)


@pytest.mark.slow
def test_a_corrupted_store_file_is_reported_and_not_served(signed_store, tmp_path):
    models = tmp_path / "models"
    shutil.copytree(signed_store.models, models)
    settings = signed_store.settings.model_copy(update={"model_dir": models})
    first, second = signed_store.ids
    with TestClient(create_app(settings)) as trainer:
        path = models / f"{second}.msgpack"
        blob = bytearray(path.read_bytes())
        blob[len(blob) // 2] ^= 0xFF
        path.write_bytes(bytes(blob))
        assert trainer.get("/healthz").json()["refused"] == []  # read when it is served
        assert trainer.get(f"/v1/models/{second}/blob").status_code == 409
        health = trainer.get("/healthz").json()
        assert [r["id"] for r in health["refused"]] == [second] and "does not match" in health["refused"][0]["reason"]
        assert health["models"] == 1
        assert trainer.app.state.resources.store.latest_envelope()[0].id == first  # the one before is published
    with TestClient(create_app(settings)) as restarted:
        assert [r["id"] for r in restarted.get("/healthz").json()["refused"]] == [second]
        assert restarted.get(f"/v1/models/{second}").status_code == 409


@pytest.mark.slow
def test_a_rollback_signs_the_older_model_anew_and_makes_it_the_latest(signed_store, tmp_path):
    models = tmp_path / "models"
    shutil.copytree(signed_store.models, models)
    settings = signed_store.settings.model_copy(update={"model_dir": models})
    first, second = signed_store.ids
    token = {"Authorization": "Bearer s3cret"}
    with TestClient(create_app(settings)) as trainer:
        before = trainer.get(f"/v1/models/{second}").json()["sequence"]
        assert trainer.post(f"/v1/models/{first}/rollback").status_code == 401
        response = trainer.post(f"/v1/models/{first}/rollback", headers=token)
        assert response.status_code == 200, response.text
        rolled = response.json()
        assert rolled["id"] == first and rolled["rollback_of"] == second and rolled["sequence"] > before
        opened = signed_store.verifier.open(first, trainer.app.state.resources.store.envelope(first))
        assert (opened.sequence, opened.rollback_of) == (rolled["sequence"], second)
        assert trainer.app.state.resources.store.latest().id == first
        again = trainer.post(f"/v1/models/{first}/rollback", headers=token)
        assert again.status_code == 409 and "latest already" in again.json()["detail"]
        assert trainer.post("/v1/models/hm-nope/rollback", headers=token).status_code == 404
    with TestClient(create_app(settings)) as restarted:  # the rollback survives a restart
        assert restarted.get(f"/v1/models/{first}").json()["sequence"] == rolled["sequence"]
        assert restarted.app.state.resources.store.latest().id == first
        assert restarted.get("/healthz").json()["refused"] == []

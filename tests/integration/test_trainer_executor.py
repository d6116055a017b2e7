"""MIMIC_TRAINER_EXECUTOR=dask://HOST:PORT: a training job's density fits run on a Dask cluster and give the model
the trainer's process pool gives alone."""

from __future__ import annotations

import functools
import threading

import msgpack
import numpy as np
import pytest
from distributed import Client, LocalCluster, get_task_stream

from services.recordings import list_recordings
from services.trainer.jobs import JobManager, fit_model_bundle
from services.trainer.schemas import TrainingJobCreate
from shared.bundle import ModelBundle

from ._trainer_fixtures import free_port, synthetic_demo, write_demo


def _fit_through_the_pool(demos, executor: str) -> ModelBundle:
    """One job through the trainer's real process pool (``JobManager``), its fit using ``executor``."""
    finished, results = threading.Event(), []

    def register(job, result):
        results.append(result)
        finished.set()
        return "model-1"

    manager = JobManager(1, on_success=register, fit=functools.partial(fit_model_bundle, executor=executor))
    try:
        job = manager.submit(TrainingJobCreate(), demos)
        assert finished.wait(240), manager.public(job.id)
    finally:
        manager.close()
    return ModelBundle.from_bytes(results[0].blob)


def _without_fit_times(bundle: ModelBundle) -> tuple:
    model = msgpack.unpackb(bundle.model.to_bytes())
    for meta in model["metadata"]["densities"].values():
        del meta["fit_seconds"]
    return model, bundle.knn.to_dict(), bundle.gmm.to_dict(), bundle.bc.to_dict()


@pytest.mark.slow
def test_density_fits_on_a_dask_cluster_give_the_process_pools_model(tmp_path):
    rng = np.random.default_rng(4)
    for episode in range(3):
        write_demo(tmp_path, *synthetic_demo(rng), episode=episode)
    demos = [(recording.id, recording.path) for recording in list_recordings(tmp_path)]
    assert len(demos) == 3
    alone = _fit_through_the_pool(demos, "process")
    port = free_port()
    with LocalCluster(n_workers=2, threads_per_worker=1, scheduler_port=port, dashboard_address=None) as cluster, \
            Client(cluster) as client:
        with get_task_stream(client) as stream:  # the tasks the cluster ran, whichever client sent them
            on_dask = _fit_through_the_pool(demos, f"dask://127.0.0.1:{port}")
    fits = [task for task in stream.data if str(task["key"]).startswith("_fit_mixture")]
    assert len(fits) == len(alone.model.metadata_["densities"])  # every density fitted on the cluster
    assert _without_fit_times(on_dask) == _without_fit_times(alone)


def test_a_bad_executor_fails_the_job_naming_the_form(tmp_path):
    with pytest.raises(ValueError, match="dask://HOST:PORT"):
        fit_model_bundle("job-1", [], {}, {}, executor="dask://nowhere")

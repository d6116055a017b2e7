"""``create_app(settings)``: the trainer's FastAPI application; its lifespan owns the store, the worker pool
and the Zenoh session."""

from __future__ import annotations

import logging
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

from fastapi import FastAPI

from services.trainer.deps import Resources
from services.trainer.jobs import FitResult, Job, JobManager, model_record, new_model_id
from services.trainer.publisher import ModelPublisher
from services.trainer.routes import api_router, health
from services.trainer.settings import TrainerSettings
from services.trainer.store import DemoCatalog, ModelStore
from shared import keys

log = logging.getLogger("mimic.trainer")


def _open(settings: TrainerSettings) -> Resources:
    store = ModelStore(settings.model_store_dir)
    publisher = ModelPublisher(settings.connect_endpoints, store, keys.alive_key(settings.robot, "trainer"))

    def register(job: Job, result: FitResult) -> str:
        record = model_record(job, result, new_model_id())
        store.save(record, result.blob)
        try:
            publisher.publish(record, result.blob)
        except Exception:  # the model is stored and served by the queryable: a failed put is not fatal
            log.exception("could not put model %s on Zenoh", record.id)
        return record.id

    jobs = JobManager(settings.workers, on_success=register)
    publisher.start()
    return Resources(settings, store, DemoCatalog(settings.data_dir), jobs, publisher)


def create_app(settings: TrainerSettings | None = None) -> FastAPI:
    settings = settings or TrainerSettings()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        resources = _open(settings)
        app.state.resources = resources
        log.info("trainer up: demos in %s, models in %s", settings.data_dir, settings.model_store_dir)
        try:
            yield
        finally:
            resources.jobs.close()
            resources.publisher.close()

    app = FastAPI(
        title="mimic trainer",
        version="1",
        description="Fits the hybrid LP kernel models of Virani et al. (2017) on recorded demonstrations.",
        lifespan=lifespan,
    )
    app.include_router(api_router)
    app.include_router(health.router)
    return app

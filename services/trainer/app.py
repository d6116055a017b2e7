"""``create_app(settings)``: the trainer's FastAPI application; its lifespan owns the store, the worker pool
and the Zenoh session."""

from __future__ import annotations

import functools
import logging
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

from fastapi import FastAPI, Request, status
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse

from services.security.signing import ModelSigner
from services.trainer.deps import Resources
from services.trainer.jobs import FitResult, Job, JobManager, fit_model_bundle, model_record, new_model_id
from services.trainer.publisher import ModelPublisher
from services.trainer.routes import api_router, health
from services.trainer.settings import TrainerSettings
from services.trainer.store import DemoCatalog, ModelStore
from shared import keys

log = logging.getLogger("mimic.trainer")


def _open(settings: TrainerSettings) -> Resources:
    signer = None if settings.model_signing_key_file is None else ModelSigner.from_file(settings.model_signing_key_file)
    store = ModelStore(settings.model_store_dir, signer)
    publisher = ModelPublisher(settings.connect_endpoints, store, keys.alive_key(settings.robot, "trainer"))

    def register(job: Job, result: FitResult) -> str:
        """A finished fit: signed and stored (its signature made now, from the fit's own bytes), then announced."""
        record = store.add(model_record(job, result, new_model_id()), result.blob)
        try:
            publisher.publish(record)
        except Exception:  # the model is stored and served by the queryable: a failed put is not fatal
            log.exception("could not put model %s on Zenoh", record.id)
        return record.id

    jobs = JobManager(settings.workers, on_success=register, max_pending=settings.max_pending_jobs,
                      keep_finished=settings.keep_finished_jobs,
                      fit=functools.partial(fit_model_bundle, executor=settings.trainer_executor))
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
    app.add_exception_handler(RequestValidationError, _invalid_request)
    app.add_middleware(BodyLimit, max_bytes=settings.max_body_bytes)
    return app


async def _invalid_request(request: Request, error: RequestValidationError) -> JSONResponse:
    """422 naming each problem's place and reason. The offending values are not echoed: NaN and Infinity,
    which Python's JSON parser accepts, have no JSON spelling."""
    problems = [{"loc": list(e.get("loc", ())), "msg": e.get("msg", ""), "type": e.get("type", "")}
                for e in error.errors()]
    return JSONResponse({"detail": problems}, status_code=status.HTTP_422_UNPROCESSABLE_CONTENT)


class BodyLimit:
    """ASGI middleware: a request whose body is over ``max_bytes`` gets 413 before anything reads it whole
    (a declared Content-Length is checked at once, a chunked body as it arrives)."""

    def __init__(self, app, max_bytes: int):
        self.app, self.max_bytes = app, max_bytes

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        declared = dict(scope.get("headers", ())).get(b"content-length")
        if declared is not None and declared.isdigit() and int(declared) > self.max_bytes:
            await self._refuse(send)
            return
        seen, refused = 0, False

        async def limited_receive():
            nonlocal seen, refused
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > self.max_bytes and not refused:  # answer now; the app sees the client go away
                    refused = True
                    await self._refuse(send)
                    return {"type": "http.disconnect"}
            return message

        async def guarded_send(message):
            if not refused:  # after a refusal the response is sent: nothing of the app's may follow
                await send(message)

        await self.app(scope, limited_receive, guarded_send)

    async def _refuse(self, send) -> None:
        body = f'{{"detail": "request body over {self.max_bytes} bytes"}}'.encode()
        await send({"type": "http.response.start", "status": 413,
                    "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())]})
        await send({"type": "http.response.body", "body": body})


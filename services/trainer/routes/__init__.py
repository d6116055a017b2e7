"""One router per resource: training jobs, models, demonstrations, health."""

from fastapi import APIRouter

from services.trainer.routes import demos, health, models, training_jobs

api_router = APIRouter(prefix="/v1")
api_router.include_router(training_jobs.router)
api_router.include_router(models.router)
api_router.include_router(demos.router)

__all__ = ["api_router", "health"]

"""One router per resource: training jobs, models, demonstrations, health."""

from fastapi import APIRouter, Depends

from services.trainer.deps import require_token_beyond_loopback
from services.trainer.routes import demos, health, models, training_jobs

#: reads are open on loopback; a trainer bound beyond it wants the token for every request but /healthz
api_router = APIRouter(prefix="/v1", dependencies=[Depends(require_token_beyond_loopback)])
api_router.include_router(training_jobs.router)
api_router.include_router(models.router)
api_router.include_router(demos.router)

__all__ = ["api_router", "health"]

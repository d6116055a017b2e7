"""``GET /healthz``: liveness plus what the trainer holds, and the stored models it refuses to serve."""

from fastapi import APIRouter

from services.trainer.deps import ResourcesDep
from services.trainer.schemas import HealthPublic

router = APIRouter(tags=["health"])


@router.get("/healthz", response_model=HealthPublic)
def healthz(resources: ResourcesDep) -> HealthPublic:
    return HealthPublic(
        status="ok", zenoh=resources.publisher.state, models=len(resources.store), jobs=resources.jobs.counts(),
        refused=resources.store.refused(),
    )

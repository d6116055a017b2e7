"""``/v1/demos``: the recorded demonstrations a training job can use."""

from fastapi import APIRouter

from services.trainer.deps import ResourcesDep
from services.trainer.schemas import DemosPublic

router = APIRouter(prefix="/demos", tags=["demos"])


@router.get("", response_model=DemosPublic)
def list_demos(resources: ResourcesDep) -> DemosPublic:
    found = [info for _, info in resources.catalog.scan().values()]
    return DemosPublic(data=found, count=len(found), logger_write_errors=resources.publisher.logger_write_errors())

"""``/v1/training-jobs``: ask for a model to be fitted, then poll the job until it succeeds or fails."""

import pathlib
from typing import Annotated

from fastapi import APIRouter, Depends, HTTPException, Path, Request, Response, status

from services.trainer.deps import Resources, ResourcesDep, require_write_token
from services.trainer.jobs import QueueFull
from services.trainer.schemas import ID_PATTERN, TrainingJobCreate, TrainingJobPublic, TrainingJobsPublic
from shared.demos import MIN_STEPS, SUCCESS_OUTCOME

router = APIRouter(prefix="/training-jobs", tags=["training-jobs"])

JobId = Annotated[str, Path(pattern=ID_PATTERN, description="job id")]
#: what a 429 tells the client to wait: about one fit of a few demonstrations
RETRY_AFTER_SECONDS = 5


def _select_demos(request: TrainingJobCreate, resources: Resources) -> list[tuple[str, pathlib.Path]]:
    """``[(id, path), ...]`` the job fits; 422 for unknown ids, 409 when a named one is not usable or nothing
    usable is recorded (the rule: shared/demos.py ``unusable_reason``)."""
    found = resources.catalog.scan()
    if request.demos is None:
        chosen = [(demo_id, path) for demo_id, (path, info) in found.items() if info.usable]
        if not chosen:
            raise HTTPException(
                status.HTTP_409_CONFLICT,
                detail=f"no usable demonstrations: {len(found)} recorded, none complete with outcome "
                f"{SUCCESS_OUTCOME!r} and at least {MIN_STEPS} steps (GET /v1/demos lists them and why)",
            )
        return chosen
    unknown = [demo_id for demo_id in request.demos if demo_id not in found]
    if unknown:
        raise HTTPException(
            status.HTTP_422_UNPROCESSABLE_CONTENT,
            detail=f"unknown demonstration ids {unknown} (GET /v1/demos lists the {len(found)} recorded ones)",
        )
    unusable = {demo_id: found[demo_id][1].unusable_reason for demo_id in request.demos if not found[demo_id][1].usable}
    if unusable:
        raise HTTPException(status.HTTP_409_CONFLICT, detail=f"demonstrations not usable for training: {unusable}")
    return [(demo_id, found[demo_id][0]) for demo_id in request.demos]


@router.post(
    "",
    response_model=TrainingJobPublic,
    status_code=status.HTTP_202_ACCEPTED,
    dependencies=[Depends(require_write_token)],
    responses={
        401: {"description": "missing or wrong bearer token"},
        409: {"description": "no usable demonstrations"},
        429: {"description": "too many training jobs queued or running; retry after the Retry-After seconds"},
        422: {"description": "invalid request or unknown demonstration id"},
    },
)
def create_training_job(
    job_in: TrainingJobCreate, resources: ResourcesDep, request: Request, response: Response
) -> TrainingJobPublic:
    """Queue a fit of the model bundle (``HybridModel`` and its baselines) on the chosen demonstrations, with the
    preset's hyper-parameters and the request's overrides; poll the Location header's URL."""
    if job_in.parent is not None and resources.store.get(job_in.parent) is None:
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT,
                            detail=f"unknown parent model {job_in.parent!r} (GET /v1/models lists them)")
    try:
        job = resources.jobs.submit(job_in, _select_demos(job_in, resources))
    except QueueFull as error:
        raise HTTPException(status.HTTP_429_TOO_MANY_REQUESTS, detail=str(error),
                            headers={"Retry-After": str(RETRY_AFTER_SECONDS)}) from None
    response.headers["Location"] = request.app.url_path_for("read_training_job", job_id=job.id)
    return resources.jobs.public(job.id)


@router.get("", response_model=TrainingJobsPublic)
def list_training_jobs(resources: ResourcesDep) -> TrainingJobsPublic:
    jobs = resources.jobs.list()
    return TrainingJobsPublic(data=jobs, count=len(jobs))


@router.get("/{job_id}", response_model=TrainingJobPublic, responses={404: {"description": "no such job"}})
def read_training_job(job_id: JobId, resources: ResourcesDep) -> TrainingJobPublic:
    job = resources.jobs.public(job_id)
    if job is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, detail=f"no training job {job_id!r} (jobs are kept until restart)")
    return job

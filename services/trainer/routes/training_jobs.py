"""``/v1/training-jobs``: ask for a model to be fitted, then poll the job until it succeeds or fails."""

import pathlib
from collections import Counter
from dataclasses import dataclass
from typing import Annotated

from fastapi import APIRouter, Depends, HTTPException, Path, Request, Response, status

from services.recordings import read_recording
from services.trainer.deps import Resources, ResourcesDep, require_write_token
from services.trainer.jobs import QueueFull
from services.trainer.schemas import ID_PATTERN, TrainingJobCreate, TrainingJobPublic, TrainingJobsPublic
from shared import demos
from shared.demos import MIN_STEPS, SUCCESS_OUTCOME

router = APIRouter(prefix="/training-jobs", tags=["training-jobs"])

JobId = Annotated[str, Path(pattern=ID_PATTERN, description="job id")]
#: what a 429 tells the client to wait: about one fit of a few demonstrations
RETRY_AFTER_SECONDS = 5


@dataclass(frozen=True)
class Selection:
    """What a job fits: ``[(id, path), ...]``, their course, robot description and robots, and the duplicates left
    out (id -> why)."""

    demos: list[tuple[str, pathlib.Path]]
    course: str
    robot_spec: str
    robots: list[str]
    dropped: dict[str, str]


#: what a model learns one of: the demonstrations' field, its name in a message, the request's field
_ONE_OF = {"course": ("course", "courses", "course"), "robot_spec": ("robot", "robots", "robot_spec")}


def _counted(chosen, field: str) -> str:
    counts = Counter(getattr(info, field) for _, info in chosen)
    return ", ".join(f"{value!r} ({n})" for value, n in sorted(counts.items()))


def _narrowed(chosen: list, field: str, wanted: str | None, where: str = "") -> tuple[str, list]:
    """The ``field`` value the job learns (``wanted``, else the newest demonstration's) and the demonstrations of
    it; 409 naming the values there are when none is of it."""
    value = wanted if wanted is not None else getattr(chosen[-1][1], field)
    kept = [(demo_id, info) for demo_id, info in chosen if getattr(info, field) == value]
    if not kept:
        what = _ONE_OF[field][0]
        raise HTTPException(status.HTTP_409_CONFLICT,
                            detail=f"no usable demonstration of {what} {value!r}{where}; the usable ones"
                            f"{' there' if where else ''} are of {_counted(chosen, field)}")
    return value, kept


def _the_one(chosen: list, field: str, wanted: str | None) -> str:
    """The one ``field`` value of the named demonstrations (and the request's ``wanted``); 409 when they mix."""
    values = {getattr(info, field) for _, info in chosen} | ({wanted} if wanted is not None else set())
    if len(values) > 1:
        what, plural, key = _ONE_OF[field]
        named = f"; the request names {what} {wanted!r}" if wanted is not None else ""
        raise HTTPException(status.HTTP_409_CONFLICT,
                            detail=f"the demonstrations are of several {plural}: {_counted(chosen, field)}{named}; "
                            f"a model learns one {what} (name its demonstrations, or \"{key}\")")
    return values.pop()


def _select_demos(request: TrainingJobCreate, resources: Resources) -> Selection:
    """The demonstrations the job fits: 422 for unknown ids, 409 when a named one is not usable, when they mix
    courses or robots or when nothing usable is recorded (the rule: shared/demos.py ``unusable_reason``). Without
    ids: the usable ones of the request's course and robot, else of the newest usable demonstration's. Duplicates
    (the same training sequence, or the same course and seed: shared/demos.py ``drop_duplicates``) are left out."""
    found = resources.catalog.scan()
    if request.demos is None:
        usable = [(demo_id, info) for demo_id, (_, info) in found.items() if info.usable]
        if not usable:
            raise HTTPException(
                status.HTTP_409_CONFLICT,
                detail=f"no usable demonstrations: {len(found)} recorded, none complete with outcome "
                f"{SUCCESS_OUTCOME!r} and at least {MIN_STEPS} steps (GET /v1/demos lists them and why)",
            )
        course, chosen = _narrowed(usable, "course", request.course)
        robot_spec, chosen = _narrowed(chosen, "robot_spec", request.robot_spec, where=f" on course {course!r}")
    else:
        unknown = [demo_id for demo_id in request.demos if demo_id not in found]
        if unknown:
            raise HTTPException(
                status.HTTP_422_UNPROCESSABLE_CONTENT,
                detail=f"unknown demonstration ids {unknown} (GET /v1/demos lists the {len(found)} recorded ones)",
            )
        chosen = [(demo_id, found[demo_id][1]) for demo_id in request.demos]
        unusable = {demo_id: info.unusable_reason for demo_id, info in chosen if not info.usable}
        if unusable:
            raise HTTPException(status.HTTP_409_CONFLICT, detail=f"demonstrations not usable for training: {unusable}")
        course = _the_one(chosen, "course", request.course)
        robot_spec = _the_one(chosen, "robot_spec", request.robot_spec)
    kept, dropped = demos.drop_duplicates(demos.Candidate(demo_id, info.course, info.seed, info.digest, info.kind)
                                          for demo_id, info in chosen)
    return Selection(demos=[(demo_id, found[demo_id][0]) for demo_id in kept], course=course, robot_spec=robot_spec,
                     robots=sorted({found[demo_id][1].robot for demo_id in kept}), dropped=dropped)


@router.post(
    "",
    response_model=TrainingJobPublic,
    status_code=status.HTTP_202_ACCEPTED,
    dependencies=[Depends(require_write_token)],
    responses={
        401: {"description": "missing or wrong bearer token"},
        409: {"description": "no usable demonstrations, or demonstrations of several courses or robots"},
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
        selection = _select_demos(job_in, resources)
        robot = read_recording(selection.demos[0][1]).robot_spec  # every selected one's (the worker checks)
        job = resources.jobs.submit(job_in, selection.demos, course=selection.course, robots=selection.robots,
                                    dropped=selection.dropped, robot=robot)
    except ValueError as error:  # the request's parameters do not fit the robot's state
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT,
                            detail=f"the request does not fit robot {selection.robot_spec!r}: {error}") from None
    except FileNotFoundError as error:  # removed since the listing
        raise HTTPException(status.HTTP_409_CONFLICT, detail=f"a demonstration file is gone: {error}") from None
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

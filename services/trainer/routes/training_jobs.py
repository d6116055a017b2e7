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


def _courses(infos) -> str:
    counts = Counter(info.course for info in infos)
    return ", ".join(f"{course!r} ({n})" for course, n in sorted(counts.items()))


def _robot_specs(infos) -> str:
    counts = Counter(info.robot_spec for info in infos)
    return ", ".join(f"{name!r} ({n})" for name, n in sorted(counts.items()))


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
        course = request.course if request.course is not None else usable[-1][1].course
        chosen = [(demo_id, info) for demo_id, info in usable if info.course == course]
        if not chosen:
            raise HTTPException(status.HTTP_409_CONFLICT,
                                detail=f"no usable demonstration of course {course!r}; the usable ones are of "
                                f"{_courses(info for _, info in usable)}")
        robot_spec = request.robot_spec if request.robot_spec is not None else chosen[-1][1].robot_spec
        of_robot = [(demo_id, info) for demo_id, info in chosen if info.robot_spec == robot_spec]
        if not of_robot:
            raise HTTPException(status.HTTP_409_CONFLICT,
                                detail=f"no usable demonstration of robot {robot_spec!r} on course {course!r}; the "
                                f"usable ones there are of {_robot_specs(info for _, info in chosen)}")
        chosen = of_robot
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
        courses = {info.course for _, info in chosen} | ({request.course} if request.course is not None else set())
        if len(courses) > 1:
            named = f"; the request names course {request.course!r}" if request.course is not None else ""
            raise HTTPException(status.HTTP_409_CONFLICT,
                                detail=f"the demonstrations are of several courses: {_courses(i for _, i in chosen)}"
                                f"{named}; a model learns one course (name its demonstrations, or \"course\")")
        course = courses.pop()
        specs = {info.robot_spec for _, info in chosen} | ({request.robot_spec} if request.robot_spec else set())
        if len(specs) > 1:
            named = f"; the request names robot {request.robot_spec!r}" if request.robot_spec is not None else ""
            raise HTTPException(status.HTTP_409_CONFLICT,
                                detail=f"the demonstrations are of several robots: "
                                f"{_robot_specs(i for _, i in chosen)}{named}; a model learns one robot (name its "
                                "demonstrations, or \"robot_spec\")")
        robot_spec = specs.pop()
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

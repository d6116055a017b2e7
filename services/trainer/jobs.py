"""Training jobs: fits run in a spawned worker process pool, never in the web server's event loop; with
``MIMIC_TRAINER_EXECUTOR=dask://HOST:PORT`` a worker hands its model's density fits to that Dask cluster.

    manager = JobManager(workers=1, on_success=register)   # register(job, FitResult) -> model id
    job = manager.submit(request, [(demo_id, path), ...])
    manager.public(job.id)                                  # TrainingJobPublic: queued/running/succeeded/failed

The request is mapped to the model's parameters once, at submission (``TrainingJobCreate.params()``, i.e.
``shared.training.resolve_params``). A worker reads the MCAP files itself (so only ids and paths cross the
process boundary), fits the model bundle (``shared.bundle.fit_bundle``: the model and the KNN/GMM/BC baselines on
the same demonstrations), reports progress (the stage of the fit and its count: recordings read, model densities
fitted) into a ``multiprocessing.Manager`` dict and returns the bundle's blob. A fit that raises fails its job; a
worker that dies (crash, kill) breaks the pool: the job it was running fails, a fresh pool is started and jobs
that had not started yet are resubmitted to it (once). The pool's workers and the manager's process exit by
themselves when the trainer is gone (``exit_with_parent``): a trainer killed with -9 leaves no orphan fitting on.
Closing cancels the queued jobs and waits for the fit in progress. Job records live in memory only, bounded:
at most ``max_pending`` jobs wait or run at once (``submit`` raises ``QueueFull`` beyond them) and only the
newest ``keep_finished`` finished records are kept (their models stay in the store).
"""

from __future__ import annotations

import contextlib
import logging
import multiprocessing
import os
import re
import secrets
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator, Mapping
from concurrent.futures import Future, ProcessPoolExecutor
from multiprocessing.managers import SyncManager
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path

from services.recordings import read_recording
from services.trainer.schemas import (
    DensityPublic,
    JobProgress,
    JobStatus,
    ModelPublic,
    TrainingJobCreate,
    TrainingJobPublic,
)
from shared import bundle
from shared.demos import INTERVENTION
from shared.models import MapFits
from shared.robot import HEXAPOD, RobotSpec

log = logging.getLogger("mimic.trainer")


#: the stage of a job while its worker reads the demonstrations (the fit's own stages: ``bundle.FIT_STAGES``)
READING = "reading demonstrations"


@dataclass(frozen=True)
class FitResult:
    """What a worker sends back: the bundle's blob and what the model record needs."""

    blob: bytes
    params: dict
    metadata: dict
    modes: list[int]
    n_dims: int
    fit_seconds: float
    #: the ids among the recordings that are interventions (their operator segments were learned)
    interventions: list[str] = field(default_factory=list)
    #: the description of the robot the model is for (``RobotSpec.to_dict``)
    robot_spec: dict = field(default_factory=HEXAPOD.to_dict)


#: ``MIMIC_TRAINER_EXECUTOR``'s default: a job's density fits run one after the other in its pool worker
PROCESS_EXECUTOR = "process"
#: ``dask://HOST:PORT``: a job's density fits run as tasks on the Dask cluster of that scheduler
DASK_EXECUTOR = re.compile(r"dask://(?P<address>[^\s/:]+:\d{1,5})")


@contextlib.contextmanager
def density_map(executor: str) -> Iterator[MapFits]:
    """The ``map`` a job's model fits its densities with: the builtin one for ``PROCESS_EXECUTOR``, one task per
    density on the cluster for ``dask://HOST:PORT`` (results in order; the client closes with the block)."""
    if executor == PROCESS_EXECUTOR:
        yield map
        return
    match = DASK_EXECUTOR.fullmatch(executor)
    if match is None:
        raise ValueError(f"the trainer executor must be {PROCESS_EXECUTOR!r} or dask://HOST:PORT, got {executor!r}")
    from distributed import Client

    with Client(f"tcp://{match['address']}", timeout="30s") as client:
        def on_cluster(function, *iterables) -> Iterator:
            for future in client.map(function, *iterables, pure=False):
                yield future.result()

        yield on_cluster


def fit_model_bundle(job_id: str, demos: list[tuple[str, str]], params: dict, progress: Mapping,
                     parent: str | None = None, executor: str = PROCESS_EXECUTOR) -> FitResult:
    """Worker entry point: read the demonstrations ``[(id, path), ...]``, fit the bundle with ``params``
    (``shared.training.resolve_params``), return its blob. ``executor`` says where the model's density fits run
    (``density_map``); the worker reads the files and fits the baselines itself either way.

    ``progress[job_id] = (started, done, total, stage)`` is written when the worker picks the job up, after
    every demonstration read (stage ``READING``, done/total recordings), after every fitted density of the model
    (``shared.bundle.FIT_STAGES[0]``, done/total densities) and as each later part of the fit begins (the
    densities' count stays).
    """
    started = time.time()
    state = {"done": 0, "total": len(demos), "stage": READING}

    def report(**changes) -> None:
        state.update(changes)
        progress[job_id] = (started, state["done"], state["total"], state["stage"])

    report()
    pairs, interventions, robot = [], [], None
    for read, (demo_id, path) in enumerate(demos, 1):
        recording = read_recording(path)
        if recording.demonstration is None:
            raise ValueError(f"demonstration {recording.id} is unreadable: {recording.problem}")
        if recording.training is None:
            raise ValueError(f"{recording.id} is a policy trial: the operator drove no step of it")
        if robot is not None and recording.robot_spec != robot:
            raise ValueError(f"{recording.id} is of robot {recording.robot_spec.name!r}, the demonstrations before it "
                             f"of {robot.name!r}: a model learns one robot")
        robot = recording.robot_spec
        pairs.append((recording.training.Z, recording.training.C))
        if recording.kind == INTERVENTION:
            interventions.append(demo_id)
        report(done=read)
    clock = time.perf_counter()
    with density_map(executor) as map_fits:
        fitted = bundle.fit_bundle(
            pairs, params, [demo_id for demo_id, _ in demos], parent,
            progress=lambda done, total: report(done=done, total=total),
            stage=lambda name: report(stage=name, **({"done": 0, "total": 0} if name == bundle.FIT_STAGES[0] else {})),
            map_fits=map_fits,
            robot=robot,
        )
    return FitResult(
        blob=fitted.to_bytes(),
        params=fitted.params,
        metadata=fitted.model.metadata_,
        modes=fitted.model.modes_.tolist(),
        n_dims=int(fitted.model.n_dims_),
        fit_seconds=time.perf_counter() - clock,
        interventions=interventions,
        robot_spec=fitted.robot.to_dict(),
    )


@dataclass
class Job:
    id: str
    request: TrainingJobCreate
    params: dict
    demo_ids: list[str]
    demo_paths: list[str]
    #: the course of the demonstrations, their robot description's name, the robots they are of, and the
    #: duplicates left out (id -> why)
    course: str = ""
    robot_spec: str = HEXAPOD.name
    robots: list[str] = field(default_factory=list)
    dropped: dict[str, str] = field(default_factory=dict)
    created: float = field(default_factory=time.time)
    status: JobStatus = JobStatus.queued
    started: float | None = None
    finished: float | None = None
    progress: JobProgress | None = None
    model_id: str | None = None
    error: str | None = None
    executor: ProcessPoolExecutor | None = None
    resubmitted: bool = False


def _describe_error(error: BaseException) -> str:
    if isinstance(error, ValueError):
        return str(error)
    return f"{type(error).__name__}: {error}"


#: seconds between a helper process's checks that the trainer that started it still runs
PARENT_CHECK_SECONDS = 0.5


def exit_with_parent(parent: int) -> None:
    """In a process the trainer spawned: exit as soon as the trainer (``parent``) is gone, rather than live on as
    an orphan. A watching thread, so a fit in progress ends at its next bytecode after the check."""

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(PARENT_CHECK_SECONDS)
        os._exit(1)

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()


class QueueFull(RuntimeError):
    """``max_pending`` jobs are queued or running already."""


class JobManager:
    """Queue of training jobs over a process pool; job records live in memory (models persist in the store)."""

    def __init__(
        self,
        workers: int,
        on_success: Callable[[Job, FitResult], str],
        fit: Callable[..., FitResult] = fit_model_bundle,
        max_pending: int = 32,
        keep_finished: int = 1000,
    ):
        self.max_pending = max_pending
        self.keep_finished = keep_finished
        self._context = multiprocessing.get_context("spawn")
        self._workers = workers
        self._on_success = on_success
        self._fit = fit
        self._sync = SyncManager(ctx=self._context)
        self._sync.start(exit_with_parent, (os.getpid(),))
        self._progress = self._sync.dict()
        self._lock = threading.RLock()
        self._jobs: dict[str, Job] = {}
        self._executor = self._new_executor()
        self._closed = False

    def _new_executor(self) -> ProcessPoolExecutor:
        return ProcessPoolExecutor(max_workers=self._workers, mp_context=self._context,
                                   initializer=exit_with_parent, initargs=(os.getpid(),))

    # ------------------------------------------------------------------ submission
    def submit(self, request: TrainingJobCreate, demos: list[tuple[str, Path]], course: str = "",
               robots: list[str] | None = None, dropped: dict[str, str] | None = None,
               robot: RobotSpec = HEXAPOD) -> Job:
        """Queue a fit of ``demos`` (of ``robot``); ValueError when the request's parameters do not fit the robot."""
        job = Job(
            id=secrets.token_hex(8),
            request=request,
            params=request.params(robot),
            robot_spec=robot.name,
            demo_ids=[demo_id for demo_id, _ in demos],
            demo_paths=[str(path) for _, path in demos],
            course=course,
            robots=list(robots or []),
            dropped=dict(dropped or {}),
        )
        with self._lock:
            pending = sum(j.status is JobStatus.queued for j in self._jobs.values())
            if pending >= self.max_pending:
                raise QueueFull(f"{pending} training jobs are queued or running (at most {self.max_pending})")
            self._jobs[job.id] = job
            self._start(job)
        return job

    def _forget_old(self) -> None:
        """Drop the oldest finished records beyond ``keep_finished`` (called with the lock held)."""
        finished = [job_id for job_id, job in self._jobs.items() if job.status is not JobStatus.queued]
        for job_id in finished[: max(0, len(finished) - self.keep_finished)]:
            del self._jobs[job_id]

    def _start(self, job: Job) -> None:
        """Hand ``job`` to the current pool (called with the lock held)."""
        for attempt in range(2):
            try:
                demos = list(zip(job.demo_ids, job.demo_paths))
                future = self._executor.submit(self._fit, job.id, demos, job.params, self._progress, job.request.parent)
                break
            except BrokenProcessPool:  # died before its done-callbacks ran: replace it once
                if attempt:
                    raise
                self._replace_executor(self._executor)
        job.executor = self._executor
        future.add_done_callback(lambda done, job=job: self._finish(job, done))

    def _replace_executor(self, broken: ProcessPoolExecutor) -> None:
        if self._executor is broken and not self._closed:
            log.warning("a worker process died; starting a new pool")
            broken.shutdown(wait=False, cancel_futures=True)
            self._executor = self._new_executor()

    # ------------------------------------------------------------------ completion (pool's thread)
    def _finish(self, job: Job, future: Future) -> None:
        progress = self._progress.pop(job.id, None) if not self._closed else None
        if progress is not None:
            job.started = progress[0]
            job.progress = JobProgress(done=progress[1], total=progress[2], stage=progress[3])
        if future.cancelled():
            self._fail(job, "the trainer shut down before the job ran")
            return
        error = future.exception()
        if isinstance(error, BrokenProcessPool):
            with self._lock:
                self._replace_executor(job.executor)
                if progress is None and not job.resubmitted and not self._closed:  # never started: retry once
                    job.resubmitted = True
                    self._start(job)
                    return
            self._fail(job, "the worker process died while fitting (crashed or killed)")
            return
        if error is not None:
            self._fail(job, _describe_error(error))
            return
        try:
            model_id = self._on_success(job, future.result())
        except Exception as error:  # storing or announcing failed: the job failed, the service goes on
            log.exception("job %s: could not register its model", job.id)
            self._fail(job, f"fitted, but the model could not be stored: {_describe_error(error)}")
            return
        with self._lock:
            job.status, job.model_id, job.finished = JobStatus.succeeded, model_id, time.time()
            self._forget_old()
        log.info("job %s succeeded: model %s", job.id, model_id)

    def _fail(self, job: Job, message: str) -> None:
        with self._lock:
            job.status, job.error, job.finished = JobStatus.failed, message, time.time()
            self._forget_old()
        log.info("job %s failed: %s", job.id, message)

    # ------------------------------------------------------------------ views
    def _public(self, job: Job, running: Mapping) -> TrainingJobPublic:
        status, started, progress = job.status, job.started, job.progress
        if status is JobStatus.queued and job.id in running:
            started, done, total, stage = running[job.id]
            status, progress = JobStatus.running, JobProgress(done=done, total=total, stage=stage)
        return TrainingJobPublic(
            id=job.id,
            status=status,
            created=job.created,
            started=started,
            finished=job.finished,
            progress=progress,
            model_id=job.model_id,
            error=job.error,
            demos=job.demo_ids,
            course=job.course,
            robot_spec=job.robot_spec,
            dropped=job.dropped,
            request=job.request,
        )

    def _running(self) -> dict:
        return {} if self._closed else self._progress.copy()

    def public(self, job_id: str) -> TrainingJobPublic | None:
        with self._lock:
            job = self._jobs.get(job_id)
            return None if job is None else self._public(job, self._running())

    def list(self) -> list[TrainingJobPublic]:
        """All jobs, oldest first."""
        with self._lock:
            running = self._running()
            return [self._public(job, running) for job in self._jobs.values()]

    def counts(self) -> dict[str, int]:
        return dict(Counter(job.status.value for job in self.list()))

    def close(self) -> None:
        """Cancel queued jobs, wait for running fits, stop the pool and the progress manager."""
        with self._lock:
            executor = self._executor
        executor.shutdown(wait=True, cancel_futures=True)
        with self._lock:
            self._closed = True
        self._sync.shutdown()


def new_model_id() -> str:
    """``hm-20261213T201500-a1b2c3``: sortable by time, unique, a valid Zenoh key chunk and file name."""
    return f"hm-{time.strftime('%Y%m%dT%H%M%S', time.gmtime())}-{secrets.token_hex(3)}"


def model_record(job: Job, result: FitResult, model_id: str) -> ModelPublic:
    """The metadata record of a fitted bundle: where it came from, the parameters it was fitted with (the
    bundle's own) and what the fit learned (``HybridModel.metadata_``)."""
    meta = result.metadata
    return ModelPublic(
        id=model_id,
        created=time.time(),
        job_id=job.id,
        demos=job.demo_ids,
        course=job.course,
        robots=job.robots,
        robot_spec=result.robot_spec,
        dropped=job.dropped,
        interventions=result.interventions,
        parent=job.request.parent,
        preset=job.request.preset,
        params=result.params,
        n_demonstrations=meta["n_demonstrations"],
        n_observations=meta["n_observations"],
        n_dims=result.n_dims,
        modes=result.modes,
        bandwidth_state=meta["bandwidth_state"],
        bandwidth_mode=meta["bandwidth_mode"],
        fit_seconds=result.fit_seconds,
        densities=[DensityPublic(name=name, **values) for name, values in meta["densities"].items()],
        blob_bytes=len(result.blob),
        schema_name=f"{bundle.SCHEMA}/v{bundle.SCHEMA_VERSION}",
    )

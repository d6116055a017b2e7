"""A grid of independent trials, serially or as Dask tasks, stored one record per trial so a sweep resumes.

    grid = sweep.Grid(courses=("default",), conditions=("nominal", "occluded"), seeds=(1, 2), policies=("bayes",),
                      demos=(10,), runs=10)
    result = sweep.run_sweep(grid, Path("out/sweep"))                     # serial, in this process
    with sweep.local_client(workers=2) as client:                         # or Client("tcp://host:8786")
        result = sweep.run_sweep(grid, Path("out/sweep"), client=client)
    result["cells"][0]  # {"robot", "course", "condition", "policy", "demos", "seed", "trials", "success", ...}

A trial is what ``mimic stress`` runs (``stress.setup`` and ``offline.run_trials``, the trial code of the
services): trial i of a cell (robot, course, condition, policy, demos, seed) starts from the i-th start pose of
``stress.setup`` and is seeded with the i-th of ``offline.trial_seeds``, so it ends the same however the grid is cut
into tasks and whichever worker runs it. The demonstrations and the bundle fitted on them are made once per
*fit unit* (course, the condition's demonstration set, demos, seed: the conditions that keep the nominal
demonstrations share one); with Dask a fit is one task (or, given ``fits``, scattered once) and every trial of the
unit takes its result, decoded once per worker process (``_decoded``).

Each finished trial is written to ``DIR/trials/<key>.json`` (atomically: a file is whole or absent) under a key
derived from every input that determines it and the code version (``code_version``: the package version and a
hash of the sources that decide a trial), by this process only: the workers need no access to ``DIR``. A sweep
run again on the same ``DIR`` runs only the trials without a record, on the fits kept in ``DIR/fits``.
``DIR/sweep.json`` names the grid, so ``summarize(DIR)`` tabulates a finished or running sweep; ``run_sweep`` also
writes ``trials.csv`` (one row per trial) and ``summary.json`` (the cells, with 95 % Wilson intervals of the failure
rate) when it ends.
"""

from __future__ import annotations

import contextlib
import csv
import functools
import hashlib
import io
import json
import math
import os
import time
from collections import OrderedDict
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass
from importlib import metadata
from pathlib import Path

import msgpack
import numpy as np
from threadpoolctl import threadpool_limits

import services
import shared
from services.courses import course_text
from services.experiment import offline, stress
from services.plant.sim import HexapodSim
from shared.policy import POLICY_KINDS, TrainedPolicies
from shared.bundle import ModelBundle
from shared.course import Course
from shared.messages import OUTCOME_COLUMNS

#: the robots a sweep can run, each with the outcome counted as its failure (an action that went wrong)
FAILURE_OUTCOME = {"hexapod": "collision"}
#: the source files under ``services/``, beside all of ``shared/``, whose change can change a trial's outcome
#: (patterns; part of ``code_version``)
TRIAL_SOURCES = ("experiment/offline.py", "experiment/stress.py", "experiment/sweep.py", "plant/sim.py",
                 "policy/*.py")
#: the 97.5 % quantile of the standard normal: two-sided 95 % intervals
Z_95 = 1.959963984540054
#: the columns of ``trials.csv``, in order
ROW_FIELDS = ("key", "robot", "course", "condition", "policy", "demos", "seed", "trial", "trial_seed", "start_x",
              "start_y", "start_heading", "outcome", "steps", "distance", "help_reason", "decision_ms_mean",
              "decision_ms_max", "seconds", "code_version")
#: what a sweep's cells may run: the policies, and the scripted expert on the same starts and plant faults
SWEEP_POLICIES = (*POLICY_KINDS, stress.EXPERT)
#: decoded bundles kept per worker process (a worker runs the trials of a few fit units at a time)
DECODED_PER_WORKER = 8


@dataclass(frozen=True)
class Grid:
    """The trials of a sweep: every robot × course × condition × seed × policy × demos, ``runs`` trials each.
    Courses are named as ``services.courses.resolve_course`` names them (a shipped name or a file's absolute
    path)."""

    courses: tuple[str, ...]
    conditions: tuple[str, ...]
    seeds: tuple[int, ...]
    policies: tuple[str, ...]
    demos: tuple[int, ...]
    runs: int
    robots: tuple[str, ...] = ("hexapod",)

    def __post_init__(self) -> None:
        for name in ("courses", "conditions", "seeds", "policies", "demos", "robots"):
            value = getattr(self, name)
            if not isinstance(value, tuple) or not value or len(set(value)) != len(value):
                raise ValueError(f"grid {name} must be a non-empty tuple without repeats, got {value!r}")
        _subset("robots", self.robots, tuple(FAILURE_OUTCOME))
        _subset("conditions", self.conditions, tuple(stress.CONDITIONS))
        _subset("policies", self.policies, SWEEP_POLICIES)
        if any(not isinstance(n, int) or n < 1 for n in self.demos):
            raise ValueError(f"grid demos must be positive integers, got {self.demos!r}")
        if not isinstance(self.runs, int) or self.runs < 1:
            raise ValueError(f"grid runs must be a positive integer, got {self.runs!r}")

    def to_dict(self) -> dict:
        return {name: list(value) if isinstance(value, tuple) else value for name, value in asdict(self).items()}

    @classmethod
    def from_dict(cls, values: dict) -> Grid:
        return cls(**{name: tuple(value) if isinstance(value, list) else value for name, value in values.items()})

    @property
    def size(self) -> int:
        return (len(self.robots) * len(self.courses) * len(self.conditions) * len(self.seeds) * len(self.policies)
                * len(self.demos) * self.runs)


def _subset(what: str, values: tuple, allowed: tuple) -> None:
    unknown = [value for value in values if value not in allowed]
    if unknown:
        raise ValueError(f"grid {what} must be some of {list(allowed)}, got unknown {unknown}")


@dataclass(frozen=True)
class TrialSpec:
    """Everything that determines one trial; ``key`` names its record."""

    robot: str
    course: str
    course_digest: str
    condition: str
    policy: str
    demos: int
    seed: int
    trial: int
    code_version: str

    @property
    def key(self) -> str:
        return _digest(json.dumps(asdict(self), sort_keys=True).encode())[:32]

    @property
    def cell(self) -> tuple:
        return self.robot, self.course, self.condition, self.policy, self.demos, self.seed

    @property
    def unit(self) -> tuple:
        """The fit unit: trials with the same one share the demonstrations and the fitted bundle."""
        return (self.robot, self.course, self.course_digest, stress.demonstration_set(self.condition, self.demos),
                self.demos, self.seed)


def _digest(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


@functools.cache
def code_version() -> str:
    """``<package version>+<hash>``: the hash covers ``shared/`` and ``TRIAL_SOURCES``, the code that decides a
    trial, so a record made by other code is not taken for this code's. Read once per process, near the time it
    imported that code."""
    root = Path(services.__file__).parent.parent
    files = sorted(Path(shared.__file__).parent.rglob("*.py"))
    files += sorted(path for pattern in TRIAL_SOURCES for path in (root / "services").glob(pattern))
    hasher = hashlib.sha256()
    for path in files:
        hasher.update(path.relative_to(root).as_posix().encode())
        hasher.update(path.read_bytes())
    return f"{metadata.version('mimic')}+{hasher.hexdigest()[:12]}"


def trial_specs(grid: Grid, digests: dict[str, str], version: str) -> list[TrialSpec]:
    """Every trial of ``grid``, cell by cell; ``digests`` maps each course to the hash of its TOML text."""
    return [TrialSpec(robot, course, digests[course], condition, policy, demos, seed, trial, version)
            for robot in grid.robots for course in grid.courses for condition in grid.conditions
            for seed in grid.seeds for demos in grid.demos for policy in grid.policies for trial in range(grid.runs)]


def course_digests(courses: tuple[str, ...]) -> dict[str, str]:
    return {course: _digest(course_text(course).encode()) for course in courses}


# ---------------------------------------------------------------------------------------------------- the work
def fit_unit(course_source: str, text: str, conditions: tuple[str, ...], runs: int, demos: int, seed: int) -> dict:
    """The demonstrations, bundle and start poses ``stress.setup`` makes for ``conditions`` (one demonstration
    set): ``{"course": text, "bundle": bytes, "digest": hash of the bundle, "starts": {condition: [pose, ...]}}``,
    plain data for a Dask task to return. ``text`` is the course's TOML, so a worker needs no file."""
    course = _course(course_source, text)
    fitted: dict = {}
    starts = {}
    for name in conditions:
        ready = stress.setup(course, name, runs, demos, seed, fitted=fitted)
        starts[name] = [list(pose) for pose in ready.starts]
    if len(fitted) != 1:
        raise ValueError(f"conditions {list(conditions)} do not share one demonstration set")
    blob = ready.policies.bundle.to_bytes()
    return {"course": text, "bundle": blob, "digest": _digest(blob), "starts": starts}


class _TimedPolicy:
    """A policy whose ``act`` calls are timed; everything else is the policy's."""

    def __init__(self, policy):
        self._policy = policy
        self.seconds: list[float] = []

    def act(self, *args, **kwargs):
        clock = time.perf_counter()
        decision = self._policy.act(*args, **kwargs)
        self.seconds.append(time.perf_counter() - clock)
        return decision

    def __getattr__(self, name):
        return getattr(self._policy, name)


def run_trial(spec: TrialSpec, fit: dict) -> dict:
    """Trial ``spec.trial`` of its cell on the fit unit's ``fit`` (``fit_unit``): its record (``ROW_FIELDS``)."""
    clock = time.perf_counter()
    course = _course(spec.course, fit["course"])
    policies = _decoded(fit["digest"], fit["bundle"])
    start = tuple(fit["starts"][spec.condition][spec.trial])
    trial_seed = offline.trial_seeds(spec.seed, spec.trial + 1)[spec.trial]
    condition = stress.CONDITIONS[spec.condition]
    sim = HexapodSim(course, conditions=condition.plant)
    if spec.policy == stress.EXPERT:
        [trial] = offline.expert_trials(course, [start], seeds=[trial_seed], sim=sim, personality=condition.expert)
        seconds = np.array([])
    else:
        timed = _TimedPolicy(policies.make(spec.policy))
        [trial] = offline.run_trials(lambda: timed, course, [start], seeds=[trial_seed], sim=sim)
        seconds = np.asarray(timed.seconds) * 1e3
    reason = trial.decisions[-1].help_reason if trial.outcome == "help" and trial.decisions else ""
    return {
        "key": spec.key, **{name: getattr(spec, name) for name in ("robot", "course", "condition", "policy", "demos",
                                                                     "seed", "trial")},
        "trial_seed": int(trial_seed), "start_x": start[0], "start_y": start[1], "start_heading": start[2],
        "outcome": trial.outcome, "steps": trial.steps, "distance": round(float(trial.distance), 4),
        "help_reason": reason, "decision_ms_mean": round(float(seconds.mean()), 3) if seconds.size else None,
        "decision_ms_max": round(float(seconds.max()), 3) if seconds.size else None,
        "seconds": round(time.perf_counter() - clock, 3), "code_version": spec.code_version,
    }


#: per process: the parsed courses and the decoded bundles of the fit units its trials ran on
_COURSES: dict[tuple[str, str], Course] = {}
_POLICIES: OrderedDict[str, TrainedPolicies] = OrderedDict()


def _course(source: str, text: str) -> Course:
    key = (source, _digest(text.encode()))
    if key not in _COURSES:
        _COURSES[key] = Course.from_toml(text, f"course {source!r}")
    return _COURSES[key]


def _decoded(digest: str, blob: bytes) -> TrainedPolicies:
    """The policies of a bundle, decoded once per process (the newest ``DECODED_PER_WORKER`` kept)."""
    if digest in _POLICIES:
        _POLICIES.move_to_end(digest)
    else:
        _POLICIES[digest] = TrainedPolicies(ModelBundle.from_bytes(blob))
        while len(_POLICIES) > DECODED_PER_WORKER:
            _POLICIES.popitem(last=False)
    return _POLICIES[digest]


# ---------------------------------------------------------------------------------------------------- the store
class TrialStore:
    """One JSON file per finished trial under ``DIR/trials``, each written whole or not at all."""

    def __init__(self, folder: Path):
        self.folder = Path(folder)
        self.trials = self.folder / "trials"

    def keys(self) -> set[str]:
        if not self.trials.is_dir():
            return set()
        return {path.stem for path in self.trials.glob("*.json")}

    def put(self, row: dict) -> None:
        write_atomically(self.trials / f"{row['key']}.json", json.dumps(row, sort_keys=True))

    def get(self, key: str) -> dict | None:
        path = self.trials / f"{key}.json"
        return json.loads(path.read_text()) if path.is_file() else None


def write_atomically(path: Path, data: str | bytes) -> None:
    """Write ``data`` to a temporary file beside ``path``, flush it to disk, then rename it over ``path``: a crash
    leaves the old file or the new one, never a part."""
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_name(f".{path.name}.{os.getpid()}.partial")
    with open(partial, "wb" if isinstance(data, bytes) else "w") as handle:
        handle.write(data)
        handle.flush()
        os.fsync(handle.fileno())
    os.replace(partial, path)


class FitStore:
    """The fit units' results (``fit_unit``) under ``DIR/fits``, one versioned msgpack file each, so a sweep run
    again refits nothing; a file is named by the unit, the code version and what its starts cover."""

    FORMAT, VERSION = "mimic.sweep-fit", 1

    def __init__(self, folder: Path, grid: Grid, version: str):
        self.folder, self.grid, self.version = Path(folder) / "fits", grid, version

    def _path(self, unit: tuple) -> Path:
        name = _digest(repr((unit, self.version, _fit_arguments(unit, self.grid)[2:4])).encode())[:32]
        return self.folder / f"{name}.msgpack"

    def get(self, unit: tuple) -> dict | None:
        path = self._path(unit)
        if not path.is_file():
            return None
        fit = msgpack.unpackb(path.read_bytes())
        if not isinstance(fit, dict) or (fit.pop("format", None), fit.pop("version", None)) != (self.FORMAT,
                                                                                                  self.VERSION):
            raise ValueError(f"{path} is no {self.FORMAT} v{self.VERSION} file: delete it to fit its unit again")
        return fit

    def put(self, unit: tuple, fit: dict) -> None:
        write_atomically(self._path(unit), msgpack.packb({"format": self.FORMAT, "version": self.VERSION, **fit}))


MANIFEST = "sweep.json"


def write_manifest(folder: Path, grid: Grid, digests: dict[str, str], version: str) -> None:
    write_atomically(Path(folder) / MANIFEST, json.dumps({"grid": grid.to_dict(), "course_digests": digests,
                                                          "code_version": version}, indent=1))


def read_manifest(folder: Path) -> tuple[Grid, dict[str, str], str]:
    path = Path(folder) / MANIFEST
    if not path.is_file():
        raise ValueError(f"{folder} holds no sweep: {path} is missing")
    values = json.loads(path.read_text())
    return Grid.from_dict(values["grid"]), values["course_digests"], values["code_version"]


# ---------------------------------------------------------------------------------------------------- running
Progress = Callable[[int, int], None]


#: Dask settings of the local cluster's workers: a trial is a Python loop in the worker's task thread, and every
#: wake-up of the worker's event loop takes the GIL from it. So no statistical profiler (sampling every 10 ms
#: slowed a trial by half) and the loop's periodic checks less often (its tick every 500 ms instead of 20 ms, the
#: system and memory monitors every 2 s and 1 s instead of 0.5 s and 0.1 s); a cluster's own workers take the same
#: as environment variables (``worker_environment``: the compose profile's, docs/sweeps.md's)
WORKER_CONFIG = {"distributed.worker.profile.enabled": False, "distributed.admin.tick.interval": "500ms",
                 "distributed.admin.system-monitor.interval": "2s",
                 "distributed.worker.memory.monitor-interval": "1s"}


def worker_environment() -> dict[str, str]:
    """``WORKER_CONFIG`` as the environment variables Dask reads it from (``DASK_`` and the key in capitals,
    ``__`` for each dot, ``_`` for each hyphen), for workers started with ``dask worker``."""
    return {"DASK_" + key.upper().replace(".", "__").replace("-", "_"): str(value)
            for key, value in WORKER_CONFIG.items()}


@contextlib.contextmanager
def local_client(workers: int | None = None) -> Iterator:
    """A Dask client on a ``LocalCluster`` of ``workers`` processes (default: one per core), one thread each."""
    import dask
    from distributed import Client, LocalCluster

    workers = workers or len(os.sched_getaffinity(0))
    with dask.config.set(WORKER_CONFIG), \
            LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None) as cluster, \
            Client(cluster) as client:
        yield client


def run_sweep(grid: Grid, folder: Path, client=None, progress: Progress | None = None,
              fits: dict | None = None) -> dict:
    """Run the trials of ``grid`` that ``folder`` holds no record of, store each, then write ``trials.csv`` and
    ``summary.json`` and return the summary (``summarize``) with ``ran`` (trials run now) and ``seconds``.
    ``client``: a ``distributed.Client`` (None: serially, here); ``progress(done, total)`` after each trial;
    ``fits`` caches ``fit_unit`` results by unit (given ones are scattered, not refitted), as ``DIR/fits`` does
    between runs."""
    clock = time.monotonic()
    folder = Path(folder)
    digests, version = course_digests(grid.courses), code_version()
    write_manifest(folder, grid, digests, version)
    store = TrialStore(folder)
    specs = trial_specs(grid, digests, version)
    done_keys = store.keys()
    missing = [spec for spec in specs if spec.key not in done_keys]
    units: dict[tuple, list[TrialSpec]] = {}
    for spec in missing:
        units.setdefault(spec.unit, []).append(spec)
    done, total = len(specs) - len(missing), len(specs)
    if progress:
        progress(done, total)
    fits = {} if fits is None else fits
    saved = FitStore(folder, grid, version)
    for unit in units:
        if unit not in fits and (fit := saved.get(unit)) is not None:
            fits[unit] = fit
    try:
        rows = _serial(units, grid, fits, saved) if client is None else _on_dask(client, units, grid, fits, saved)
        for row in rows:
            store.put(row)
            done += 1
            if progress:
                progress(done, total)
    finally:
        if store.keys():
            write_outputs(folder)
    result = summarize(folder)
    return {**result, "ran": len(missing), "seconds": round(time.monotonic() - clock, 2)}


def fit_units(grid: Grid) -> dict:
    """Every fit unit of ``grid`` fitted here, as ``run_sweep``'s ``fits`` takes them."""
    units = dict.fromkeys(spec.unit for spec in trial_specs(grid, course_digests(grid.courses), code_version()))
    return {unit: fit_unit(*_fit_arguments(unit, grid)) for unit in units}


def _fit_arguments(unit: tuple, grid: Grid) -> tuple:
    """``fit_unit``'s arguments for ``unit``: the starts of every condition of the grid in its demonstration set,
    so the fit is the same whichever of its trials are missing."""
    _, course, _, demo_set, demos, seed = unit
    conditions = tuple(name for name in grid.conditions if stress.demonstration_set(name, demos) == demo_set)
    return course, course_text(course), conditions, grid.runs, demos, seed


def _serial(units: dict, grid: Grid, fits: dict, saved: FitStore) -> Iterator[dict]:
    """The trials here, one after the other, on one BLAS and OpenMP thread as a Dask worker runs them (its nanny
    sets ``OMP_NUM_THREADS=1`` and the like): the same arithmetic, so the same fits and outcomes."""
    with threadpool_limits(limits=1):
        for unit, specs in units.items():
            if unit not in fits:
                fits[unit] = fit_unit(*_fit_arguments(unit, grid))
                saved.put(unit, fits[unit])
            for spec in specs:
                yield run_trial(spec, fits[unit])


def _on_dask(client, units: dict, grid: Grid, fits: dict, saved: FitStore) -> Iterator[dict]:
    """Submit one task per fit unit (or scatter its given fit) and one per trial; yield the records as they end.
    A task whose worker dies is run again elsewhere by the scheduler (a lost fit too). Workers must run this
    code (``code_version``): ValueError naming those that do not."""
    from distributed import as_completed

    versions = client.run(code_version)
    mine = code_version()
    other = {worker: version for worker, version in versions.items() if version != mine}
    if other:
        raise ValueError(f"the sweep runs mimic {mine} but these workers run other code: {other}")
    run = os.urandom(4).hex()  # task names unique to this call, so a reused client recomputes nothing stale
    futures, fitting = [], {}  # trial futures; fit futures by key, with their unit
    for unit, specs in units.items():
        if unit in fits:
            # in a list: scatter takes a dict for {key: data}; on every worker, so one that dies loses no copy
            [fit] = client.scatter([fits[unit]], broadcast=True)
        else:
            fit = client.submit(fit_unit, *_fit_arguments(unit, grid),
                                key=f"fit-{_digest(repr(unit).encode())[:16]}-{run}")
            fitting[fit.key] = (fit, unit)
        futures += [client.submit(run_trial, spec, fit, key=f"trial-{spec.key}-{run}") for spec in specs]
    try:
        for future in as_completed(futures + [fit for fit, _ in fitting.values()]):
            if future.key in fitting:  # kept in DIR/fits for a run after this one
                saved.put(fitting[future.key][1], future.result())
                continue
            yield future.result()
            future.release()
    finally:
        client.cancel(futures + [fit for fit, _ in fitting.values()])


# ---------------------------------------------------------------------------------------------------- summaries
def wilson_interval(k: int, n: int, z: float = Z_95) -> tuple[float, float]:
    """The Wilson score interval of a binomial proportion k/n (``z``: 95 % two-sided); (0, 1) when n is 0."""
    if not 0 <= k <= n:
        raise ValueError(f"need 0 <= k <= n, got k={k}, n={n}")
    if n == 0:
        return 0.0, 1.0
    p, z2 = k / n, z * z
    centre = (p + z2 / (2 * n)) / (1 + z2 / n)
    half = z * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / (1 + z2 / n)
    return max(0.0, centre - half), min(1.0, centre + half)


def cell_summary(cell: tuple, rows: list[dict]) -> dict:
    """One cell of ``--json``: its inputs, the trials done, outcome counts and the failure rate's interval."""
    robot, course, condition, policy, demos, seed = cell
    counts = {column: sum(row["outcome"] == outcome for row in rows) for outcome, column in OUTCOME_COLUMNS.items()}
    failure = sum(row["outcome"] == FAILURE_OUTCOME[robot] for row in rows)
    low, high = wilson_interval(failure, len(rows))
    return {"robot": robot, "course": course, "condition": condition, "policy": policy, "demos": demos, "seed": seed,
            "trials": len(rows), "success": counts["success"], "failure": failure, "help": counts["help"],
            "timeout": counts["timeout"], "failure_ci": [round(low, 4), round(high, 4)]}


def pooled(cells: list[dict], by: tuple[str, ...] = ("condition", "policy")) -> list[dict]:
    """The cells added up by ``by`` (default: per condition and policy, over robots, courses, demos and seeds)."""
    groups: dict[tuple, dict] = {}
    for cell in cells:
        group = groups.setdefault(tuple(cell[name] for name in by), {**{name: cell[name] for name in by},
                                  "trials": 0, "success": 0, "failure": 0, "help": 0, "timeout": 0})
        for column in ("trials", "success", "failure", "help", "timeout"):
            group[column] += cell[column]
    for group in groups.values():
        group["failure_ci"] = [round(v, 4) for v in wilson_interval(group["failure"], group["trials"])]
    return list(groups.values())


def grid_rows(folder: Path) -> tuple[Grid, list[TrialSpec], list[dict]]:
    """The grid of the sweep in ``folder``, its trials and the records of those finished so far."""
    grid, digests, version = read_manifest(folder)
    specs = trial_specs(grid, digests, version)
    store = TrialStore(folder)
    present = store.keys()
    return grid, specs, [store.get(spec.key) for spec in specs if spec.key in present]


def summarize(folder: Path) -> dict:
    """``{"cells": [cell_summary, ...], "trials": N, "expected": M}`` of the sweep in ``folder``: the cells of its
    grid with the trials finished so far (``expected``: the grid's size)."""
    _, specs, rows = grid_rows(folder)
    by_cell: dict[tuple, list[dict]] = {spec.cell: [] for spec in specs}
    for row in rows:
        by_cell[(row["robot"], row["course"], row["condition"], row["policy"], row["demos"], row["seed"])].append(row)
    cells = [cell_summary(cell, found) for cell, found in by_cell.items()]
    return {"cells": cells, "trials": len(rows), "expected": len(specs)}


def write_outputs(folder: Path) -> None:
    """``trials.csv`` (one row per finished trial of the grid, ``ROW_FIELDS``) and ``summary.json``."""
    _, _, rows = grid_rows(folder)
    text = io.StringIO()
    writer = csv.DictWriter(text, fieldnames=ROW_FIELDS, lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    write_atomically(Path(folder) / "trials.csv", text.getvalue())
    summary = summarize(folder)
    write_atomically(Path(folder) / "summary.json", json.dumps({**summary, "pooled": pooled(summary["cells"])},
                                                               indent=1))

"""Request and response bodies of the trainer's REST API (``XCreate`` in, ``XPublic`` out)."""

from __future__ import annotations

import json
from enum import Enum
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, StringConstraints, field_validator, model_validator

from shared import training
from shared.density import SOLVERS
from shared.gait import STATE_DIMS, WALK_MODES
from shared.keys import ID_PATTERN
from shared.models import MODE_DENSITIES, STATE_MOVES

ResourceId = Annotated[str, StringConstraints(pattern=ID_PATTERN)]
#: kernel width in metres / radians: anything above MAX_BANDWIDTH is wider than any course or than 2π
MAX_BANDWIDTH = 100.0
Bandwidth = Annotated[float, Field(gt=0, le=MAX_BANDWIDTH, allow_inf_nan=False)]
Bandwidths = Bandwidth | Annotated[list[Bandwidth], Field(min_length=STATE_DIMS, max_length=STATE_DIMS)] | Literal["cv"]
Coordinate = Annotated[float, Field(ge=-1e6, le=1e6, allow_inf_nan=False)]


#: shortest period accepted (m or rad); the wrapped kernel sums ~bandwidth/period images
MIN_PERIOD = 1e-3


class PeriodicDim(BaseModel):
    """A periodic state dimension and its period ``[low, high)``."""

    model_config = ConfigDict(extra="forbid")

    dim: int = Field(ge=0, lt=STATE_DIMS, description="state dimension: 0=x, 1=y, 2=θ")
    low: Coordinate
    high: Coordinate

    @model_validator(mode="after")
    def _ordered(self) -> PeriodicDim:
        if not self.high - self.low >= MIN_PERIOD:
            raise ValueError(
                f"periodic dimension {self.dim}: high ({self.high}) must exceed low ({self.low}) by at least {MIN_PERIOD}"
            )
        return self


class TrainingJobCreate(BaseModel):
    """What to fit: which demonstrations, a preset of the model's hyper-parameters and the ones to override.

    Every hyper-parameter left out (or null) takes the preset's value; ``params()`` is the result, mapped once,
    by ``shared.training.resolve_params``.
    """

    model_config = ConfigDict(extra="forbid")

    demos: list[ResourceId] | None = Field(
        None,
        min_length=1,
        max_length=10_000,
        description="demonstration ids (GET /v1/demos); default: every complete demonstration that reached the goal",
    )
    parent: ResourceId | None = Field(
        None, description="the model this one improves on (GET /v1/models); recorded in its lineage",
    )
    course: Annotated[str, StringConstraints(min_length=1, max_length=1024)] | None = Field(
        None, description="the course whose demonstrations to fit (a shipped name or the course file's path, as GET "
        "/v1/demos lists it); default: the course of the newest usable demonstration. A model learns one course: "
        "demonstrations of several are refused",
    )
    preset: Literal[training.PRESET_NAMES] = Field(  # type: ignore[valid-type]
        training.DEFAULT_PRESET,
        description="the hyper-parameters the fields below override: 'hexapod' (measured best on the hexapod "
        "course) or 'paper' (the paper's settings). "
        + "; ".join(f"{name}: {json.dumps(training.preset_params(name))}" for name in training.PRESET_NAMES),
    )
    bandwidth: Bandwidths | None = Field(
        None, description="kernel standard deviation (m, m, rad): one number, one per (x, y, θ), or 'cv'"
    )
    nu: Annotated[float, Field(gt=0, le=1, allow_inf_nan=False)] | None = Field(
        None, description="weight ν of the LP's error margin σ"
    )
    mode_pooling: Annotated[float, Field(ge=0, le=1, allow_inf_nan=False)] | None = Field(
        None, description="weight of the pooled rule p(m'|x) mixed into p(m'|x, m); 0 = the paper's mode model",
    )
    mode_density: Literal[MODE_DENSITIES] | None = Field(  # type: ignore[valid-type]
        None, description="estimator of the mode model's densities: 'lp' (Eq. 9, the paper) or 'kernel' "
        "(a kernel on every decision pose, equal weights)",
    )
    solver: Literal[SOLVERS] | None = Field(None, description="LP solver")  # type: ignore[valid-type]
    periodic: list[PeriodicDim] | None = Field(
        None, max_length=STATE_DIMS, description="periodic state dimensions; [] for none"
    )
    initial_mode: Literal[WALK_MODES] | None = Field(  # type: ignore[valid-type]
        None,
        description="mode the robot is in before each demonstration's first command (e.g. 1 = HS at rest); "
        "adds that first decision to the mode model",
    )
    state_moves: Literal[STATE_MOVES] | None = Field(  # type: ignore[valid-type]
        None, description="how the state model predicts: 'absolute' (the paper: the demonstrated end poses) or "
        "'displacement' (the demonstrated moves applied to the current pose)",
    )

    @field_validator("demos")
    @classmethod
    def _distinct_demos(cls, demos: list[str] | None) -> list[str] | None:
        if demos is not None and len(set(demos)) != len(demos):
            raise ValueError("demos must not repeat an id")
        return demos

    @model_validator(mode="after")
    def _resolvable(self) -> TrainingJobCreate:
        self.params()  # the combination must make a model (a dimension named once, no width beyond its period)
        return self

    def overrides(self) -> dict:
        """The hyper-parameters this request sets (encoded as ``shared.training`` takes them)."""
        return self.model_dump(mode="json", exclude={"demos", "preset", "parent", "course"}, exclude_none=True)

    def params(self) -> dict:
        """The model's parameters: the preset with this request's overrides."""
        return training.resolve_params(self.overrides(), preset=self.preset)


class JobStatus(str, Enum):
    queued = "queued"
    running = "running"
    succeeded = "succeeded"
    failed = "failed"


class JobProgress(BaseModel):
    """Where a running job is: its stage and that stage's count (the demonstrations read; then the model's
    densities fitted out of all it needs, a count that stays while the coverage and the baselines are fitted)."""

    done: int
    total: int
    stage: str = Field("", description="'reading demonstrations', 'model densities', 'coverage', 'knn baseline', "
                       "'gmm baseline' (most of the time) or 'bc baseline'")


class TrainingJobPublic(BaseModel):
    id: str
    status: JobStatus
    created: float = Field(description="Unix time the job was accepted")
    started: float | None = None
    finished: float | None = None
    progress: JobProgress | None = None
    model_id: str | None = Field(None, description="the fitted model, once succeeded")
    error: str | None = Field(None, description="why the job failed")
    demos: list[str] = Field(description="demonstrations the job fits")
    course: str = Field(description="the course of those demonstrations")
    dropped: dict[str, str] = Field(
        default_factory=dict, description="demonstration id -> why the job left it out: a duplicate of one it fits "
        "(the same training sequence, or the same course and seed)")
    request: TrainingJobCreate


class TrainingJobsPublic(BaseModel):
    data: list[TrainingJobPublic]
    count: int


class DensityPublic(BaseModel):
    """One fitted LP density of the model: ``state/<m>`` (p(x'|x,m)) or ``mode/<l>-><m>`` (p(x|l,m))."""

    name: str
    n_samples: int = Field(description="training samples N")
    components: int = Field(description="kernels with non-zero weight S")
    sigma: float | None = Field(description="LP error margin σ at the optimum (None: not an LP fit)")
    objective: float | None
    bandwidth: list[float]
    fit_seconds: float


class ModelParams(BaseModel):
    """The hyper-parameters a model was fitted with (``HybridModel``'s, as its blob's "hyper" section holds them)."""

    model_config = ConfigDict(extra="forbid")

    bandwidth: float | list[float] | Literal["cv"]
    nu: float
    solver: str
    periodic: list[PeriodicDim]
    mode_pooling: float
    mode_density: str
    initial_mode: int | None
    state_moves: str


class ModelPublic(BaseModel):
    id: str
    created: float
    job_id: str | None = None
    demos: list[str] = Field(description="the recordings the model and its baselines were fitted on")
    course: str = Field("", description="the course of those recordings ('' for a model recorded before courses "
                        "were named)")
    robots: list[str] = Field(default_factory=list, description="the robots those recordings are of")
    dropped: dict[str, str] = Field(default_factory=dict, description="recordings the job left out as duplicates, "
                                    "and why")
    interventions: list[str] = Field(description="those of ``demos`` that are interventions (takeovers)")
    parent: str | None = Field(None, description="the model this one improves on")
    preset: str = Field(description="the preset the training request started from")
    params: ModelParams = Field(description="the hyper-parameters: the preset with the request's overrides")
    n_demonstrations: int
    n_observations: int
    n_dims: int
    modes: list[int] = Field(description="mode codes the model knows (the gait codes present in the demos)")
    bandwidth_state: list[float] = Field(description="kernel widths of the state densities (x', x) as fitted")
    bandwidth_mode: list[float] = Field(description="kernel widths of the mode densities as fitted")
    fit_seconds: float = Field(description="wall time of the whole fit (model and baselines)")
    densities: list[DensityPublic]
    blob_bytes: int
    schema_name: str = Field(description="schema of the blob (GET .../blob): a model bundle")
    sequence: int | None = Field(None, description="the number signed with the bundle (larger: newer); a policy takes "
                                                   "only a model with a larger one than it runs")
    rollback_of: str | None = Field(None, description="the model a rollback to this one undid (POST .../rollback)")


class RefusedModelPublic(BaseModel):
    """A model found in the store folder that the trainer does not serve: unsigned, foreign or corrupted."""

    id: str
    file: str
    reason: str


class ModelsPublic(BaseModel):
    data: list[ModelPublic]
    count: int
    refused: list[RefusedModelPublic] = Field(default_factory=list,
                                              description="models in the store not served, and why")


class DemoPublic(BaseModel):
    id: str
    robot: str
    episode: str = Field(description="the plant's episode id")
    course: str
    seed: int | None = Field(description="the plant's seed of the episode")
    outcome: str
    complete: bool
    steps: int = Field(description="commanded steps (Z, C) pairs")
    kind: Literal["demonstration", "intervention", "trial"] = Field(
        description="who drove it: the operator; a policy, then the operator after its call for help (training "
                    "learns the operator's part, from the takeover pose); a policy throughout (never trained on)")
    operator_steps: int = Field(description="steps the operator commanded")
    takeover_seq: int | None = Field(description="an intervention's takeover pose")
    model_id: str = Field(description="the model the policy ran, '' when no policy drove")
    start: list[float] | None = Field(description="the first pose (x, y, θ), if any was recorded")
    digest: str | None = Field(None, description="fingerprint of its training sequence (shared/demos.py "
                               "training_digest): equal for recordings that teach the same; None if unreadable")
    usable: bool = Field(description="a training job may use it (complete, reached the goal, an operator drove "
                                     "≥ 2 steps)")
    unusable_reason: str | None = Field(description="why it is not usable (None when it is)")


class DemosPublic(BaseModel):
    data: list[DemoPublic]
    count: int
    logger_write_errors: dict[str, str] = Field(
        default_factory=dict, description="robot -> why its logger could not write its last file (from the loggers' "
                                          "stats on the bus): demonstrations it recorded may be missing")


class HealthPublic(BaseModel):
    status: Literal["ok"]
    zenoh: Literal["disabled", "connecting", "connected"]
    models: int
    jobs: dict[str, int]
    refused: list[RefusedModelPublic] = Field(default_factory=list,
                                              description="models in the store not served, and why")

"""Request and response bodies of the trainer's REST API (``XCreate`` in, ``XPublic`` out)."""

from __future__ import annotations

import json
from enum import Enum
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, StringConstraints, field_validator, model_validator

from shared import training
from shared.density import SOLVERS
from shared.keys import ID_PATTERN
from shared.models import MODE_DENSITIES, STATE_MOVES
from shared.robot import HEXAPOD, MAX_DIMS, SHIPPED, spec_named

ResourceId = Annotated[str, StringConstraints(pattern=ID_PATTERN)]
#: kernel width in metres / radians: anything above MAX_BANDWIDTH is wider than any course or than 2π
MAX_BANDWIDTH = 100.0
Bandwidth = Annotated[float, Field(gt=0, le=MAX_BANDWIDTH, allow_inf_nan=False)]
Bandwidths = Bandwidth | Annotated[list[Bandwidth], Field(min_length=1, max_length=MAX_DIMS)] | Literal["cv"]
Coordinate = Annotated[float, Field(ge=-1e6, le=1e6, allow_inf_nan=False)]


#: shortest period accepted (m or rad); the wrapped kernel sums ~bandwidth/period images
MIN_PERIOD = 1e-3


class PeriodicDim(BaseModel):
    """A periodic state dimension and its period ``[low, high)``."""

    model_config = ConfigDict(extra="forbid")

    dim: int = Field(ge=0, lt=MAX_DIMS, description="state dimension, in the robot description's order (the "
                     "hexapod: 0=x, 1=y, 2=θ)")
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
    robot_spec: Annotated[str, StringConstraints(min_length=1, max_length=64)] | None = Field(
        None, description="the robot whose demonstrations to fit, by its description's name (GET /v1/demos lists "
        f"each one's robot_spec; shipped: {sorted(SHIPPED)}); default: the robot of the newest usable "
        "demonstration. A model learns one robot: demonstrations of several are refused",
    )
    preset: Literal[training.PRESET_NAMES] = Field(  # type: ignore[valid-type]
        training.DEFAULT_PRESET,
        description="the hyper-parameters the fields below override: 'hexapod' (measured best on the hexapod "
        "course; on another robot, with its description's kernel widths, periodic dimensions and initial mode) or "
        "'paper' (the paper's settings). "
        + "; ".join(f"{name}: {json.dumps(training.preset_params(name))}" for name in training.PRESET_NAMES),
    )
    bandwidth: Bandwidths | None = Field(
        None, description="kernel standard deviation: one number, one per state dimension (the hexapod: m, m, rad "
        "for x, y, θ), or 'cv'"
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
        None, max_length=MAX_DIMS, description="periodic state dimensions; [] for none"
    )
    initial_mode: Annotated[int, Field(ge=-2**31, lt=2**31)] | None = Field(
        None,
        description="mode the robot is in before each demonstration's first command (one of its modes, e.g. the "
        "hexapod's 1 = HS at rest); adds that first decision to the mode model",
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
        # the combination must make a model (a dimension named once, no width beyond its period); a robot that is
        # not shipped is known only from its demonstrations, when the job is submitted
        if self.robot_spec is None or self.robot_spec in SHIPPED:
            self.params(HEXAPOD if self.robot_spec is None else spec_named(self.robot_spec))
        return self

    def overrides(self) -> dict:
        """The hyper-parameters this request sets (encoded as ``shared.training`` takes them)."""
        return self.model_dump(mode="json", exclude={"demos", "preset", "parent", "course", "robot_spec"},
                               exclude_none=True)

    def params(self, robot=HEXAPOD) -> dict:
        """The model's parameters on ``robot`` (a ``RobotSpec``): the preset with this request's overrides."""
        return training.resolve_params(self.overrides(), preset=self.preset, robot=robot)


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
    robot_spec: str = Field("hexapod", description="the robot of those demonstrations (its description's name)")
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
    robot_spec: dict = Field(default_factory=HEXAPOD.to_dict, description="the description of the robot the model "
                             "is for (shared/robot.py RobotSpec.to_dict; a model recorded before it: the hexapod's)")
    dropped: dict[str, str] = Field(default_factory=dict, description="recordings the job left out as duplicates, "
                                    "and why")
    interventions: list[str] = Field(description="those of ``demos`` that are interventions (takeovers)")
    parent: str | None = Field(None, description="the model this one improves on")
    preset: str = Field(description="the preset the training request started from")
    params: ModelParams = Field(description="the hyper-parameters: the preset with the request's overrides")
    n_demonstrations: int
    n_observations: int
    n_dims: int
    modes: list[int] = Field(description="mode codes the model knows (the robot's modes present in the demos)")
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
    robot_spec: str = Field("hexapod", description="the name of the robot description the plant recorded it with "
                            "(a recording without one: the hexapod)")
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
    start: list[float] | None = Field(description="the first pose (the hexapod: x, y, θ), if any was recorded")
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

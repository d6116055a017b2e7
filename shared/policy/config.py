"""The Bayesian policy's settings in one frozen object: the filter's, the measurement model's, the coverage
rule's and the step guard's, each with its default and its check."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

from shared.filter import FilterConfig
from shared.guard import GuardConfig
from shared.robot import HEXAPOD


@dataclass(frozen=True)
class BayesConfig:
    """Settings of ``BayesPolicy`` (shared/policy/bayes.py).

    filter                 -- ``FilterConfig``: every particle-filter setting (shared/filter/config.py)
    measurement_std        -- per-dimension std of the Gaussian measurement model (default: the hexapod
                              description's, x m, y m, θ rad)
    outlier_weight         -- the measurement model's share of outliers
    coverage_help          -- call for help when the robot leaves what the demonstrations cover (shared/coverage.py)
    coverage_scale_guarded -- with the step guard on, the coverage rule calls for help only this many times
                              beyond its threshold (the guard sees the collisions; coverage is left for what only
                              it sees, a robot far out of the demonstrations)
    duration_help          -- on a robot without a map (no course given to ``reset``), call for help when the episode
                              has run as many steps as the longest demonstration and not ended (shared/coverage.py)
    guard                  -- ``GuardConfig`` of the step guard (shared/guard.py), used on a course with a map;
                              None: no step guard
    seed                   -- the filter's random stream (an episode's seed overrides it)
    """

    filter: FilterConfig = field(default_factory=FilterConfig)
    measurement_std: tuple[float, ...] = HEXAPOD.measurement_std
    outlier_weight: float = 0.0
    coverage_help: bool = True
    coverage_scale_guarded: float = 1.5
    duration_help: bool = True
    guard: GuardConfig | None = field(default_factory=GuardConfig)
    seed: int | None = 0

    def __post_init__(self) -> None:
        if not isinstance(self.filter, FilterConfig):
            raise ValueError(f"filter must be a FilterConfig, got {type(self.filter).__name__}")
        if self.guard is not None and not isinstance(self.guard, GuardConfig):
            raise ValueError(f"guard must be a GuardConfig or None, got {type(self.guard).__name__}")
        try:
            std = tuple(float(s) for s in self.measurement_std)
        except (TypeError, ValueError):
            std = ()
        if not std or not all(math.isfinite(s) and s > 0 for s in std):
            raise ValueError(f"measurement_std must be positive numbers, one per state dimension, got "
                             f"{self.measurement_std!r}")
        object.__setattr__(self, "measurement_std", std)
        if isinstance(self.outlier_weight, bool) or not 0.0 <= self.outlier_weight < 1.0:
            raise ValueError(f"outlier_weight must lie in [0, 1), got {self.outlier_weight!r}")
        if not isinstance(self.coverage_help, bool):
            raise ValueError(f"coverage_help must be a bool, got {self.coverage_help!r}")
        if not isinstance(self.duration_help, bool):
            raise ValueError(f"duration_help must be a bool, got {self.duration_help!r}")
        scale = self.coverage_scale_guarded
        if isinstance(scale, bool) or not isinstance(scale, (int, float)) or not 1.0 <= scale <= 10.0:
            raise ValueError(f"coverage_scale_guarded must be a number in [1, 10], got {scale!r}")
        if self.seed is not None and (isinstance(self.seed, bool) or not isinstance(self.seed, int)):
            raise ValueError(f"seed must be None or an int, got {self.seed!r}")

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, values: dict) -> BayesConfig:
        """A config from a (partial, nested) dict such as ``{"filter": {"n_particles": 400}, "guard": None}``;
        unknown keys are a ValueError naming them."""
        if not isinstance(values, dict):
            raise ValueError(f"a BayesConfig is a JSON object, got {values!r}")
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"unknown BayesConfig setting(s) {unknown}; expected some of {sorted(known)} "
                             f"(the filter's settings go under 'filter', the guard's under 'guard')")
        values = dict(values)
        if "filter" in values:
            values["filter"] = FilterConfig.from_dict(_mapping("filter", values["filter"]))
        if values.get("guard") is not None:
            guard = _mapping("guard", values["guard"])
            known_guard = {f.name for f in dataclasses.fields(GuardConfig)}
            if set(guard) - known_guard:
                raise ValueError(f"unknown guard setting(s) {sorted(set(guard) - known_guard)}; expected some of "
                                 f"{sorted(known_guard)}")
            values["guard"] = GuardConfig(**guard)
        if "measurement_std" in values and isinstance(values["measurement_std"], list):
            values["measurement_std"] = tuple(values["measurement_std"])
        return cls(**values)

    def replace(self, **changes) -> BayesConfig:
        return dataclasses.replace(self, **changes)


def _mapping(name: str, value) -> dict:
    if not isinstance(value, dict):
        raise ValueError(f"{name} must be an object of settings, got {value!r}")
    return value

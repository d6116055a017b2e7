"""Every setting of the particle filter in one frozen object: its default, its meaning and its check.

    from shared.filter import FilterConfig, ParticleFilter
    config = FilterConfig(n_particles=400)                  # the defaults are the ones mimic's policy runs
    pf = ParticleFilter(model, measurement, config, rng=0)
    FilterConfig.from_dict({"propagation": "importance"})   # unknown names are a ValueError

``ALGORITHM_1`` is the filter exactly as the paper's Algorithm 1 writes it (no measurement injection, executed
commands not fed back, measurements of the current pose only), with the 200 particles of §4: the pipe robot's
reproduction and the filter's own tests start from it.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from shared.filter.kernels import BACKENDS, NUMBA_AVAILABLE, TRUNCATION_WIDTHS
from shared.filter.proposals import CANDIDATE_MODES, PROPAGATIONS

#: what the particles do with the mode the robot executed (``FilterConfig.executed_mode``)
EXECUTED_MODE_RULES = ("ignored", "relabel", "redraw")


def _number(value) -> bool:
    return not isinstance(value, (bool, np.bool_)) and isinstance(value, (int, float, np.integer, np.floating))


def _count(value) -> bool:
    return not isinstance(value, (bool, np.bool_)) and isinstance(value, (int, np.integer))


@dataclass(frozen=True)
class FilterConfig:
    """The particle filter's settings (``ParticleFilter(model, measurement, config, rng)``).

    n_particles          -- N_p
    propagation          -- "sample" (exact draws), "importance" (Algorithm 3) or "rao-blackwell"
                            (shared/filter/proposals.py, one class each)
    n_candidates         -- N_q, candidates per particle for "importance"
    radius               -- η of the ball B_η(x) for "importance" (scalar or per dimension); None = every move
                            seen in the model's components plus 3 kernel widths, per dimension
    candidate_modes      -- how "importance" draws its candidate modes: "uniform" (the authors' code) or
                            "transition", from p(m_{t+1} | m_t) (the paper's text)
    help_threshold       -- call for help when the share of the most likely mode is below this (paper §5.2: 25 %)
    init_spread          -- std (scalar or per dimension) of the prior around z0; None = the measurement model's
    backend              -- "numba" or "numpy" for the mode densities and the importance kernel (same choices)
    truncation           -- the mode densities sum only the kernels within this many kernel widths of a particle,
                            so a step's cost depends on the kernels near the particles; None sums every kernel
    measurement_injection -- share of the particles redrawn around each measurement before the correction
                            (sensor resetting, Lenser & Veloso 2000): a data-driven motion model predicts only the
                            moves seen in the demonstrations, and off that tube the cloud would lose the robot.
                            0 is Algorithm 1 as written
    executed_mode        -- what the particles do with the mode the robot executed after each decision (the
                            information vector of §2.2 holds the executed modes): "redraw" — every particle takes
                            it, and one that moved under another mode draws its move again under it (needed when
                            modes differ in something the state does not show, the hexapod's gait height);
                            "relabel" — every particle takes it and keeps its move (the authors' 1-D code,
                            map_mode1.m); "ignored" — Algorithm 1 as written
    max_measurement_lag  -- how many steps late a measurement may be: each particle keeps its ancestors' states
                            over that many steps and a late measurement weights them by the state they had then
    """

    n_particles: int = 300
    propagation: str = "sample"
    n_candidates: int = 32
    radius: float | tuple[float, ...] | None = None
    candidate_modes: str = "uniform"
    help_threshold: float = 0.25
    init_spread: float | tuple[float, ...] | None = None
    backend: str = "numba"
    truncation: float | None = TRUNCATION_WIDTHS
    measurement_injection: float = 0.1
    executed_mode: str = "redraw"
    max_measurement_lag: int = 5

    def __post_init__(self) -> None:
        for name in ("n_particles", "n_candidates"):
            if not _count(getattr(self, name)) or getattr(self, name) < 1:
                raise ValueError(f"{name} must be a positive integer, got {getattr(self, name)!r}")
        if self.propagation not in PROPAGATIONS:
            raise ValueError(f"propagation must be one of {PROPAGATIONS}, got {self.propagation!r}")
        if self.candidate_modes not in CANDIDATE_MODES:
            raise ValueError(f"candidate_modes must be one of {CANDIDATE_MODES}, got {self.candidate_modes!r}")
        if self.backend not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}, got {self.backend!r}")
        if self.backend == "numba" and not NUMBA_AVAILABLE:
            raise ValueError("backend='numba' needs the numba package; install it or use backend='numpy'")
        if self.executed_mode not in EXECUTED_MODE_RULES:
            raise ValueError(f"executed_mode must be one of {EXECUTED_MODE_RULES}, got {self.executed_mode!r}")
        if not _number(self.help_threshold) or not 0.0 <= self.help_threshold <= 1.0:
            raise ValueError(f"help_threshold must lie in [0, 1], got {self.help_threshold!r}")
        if not _number(self.measurement_injection) or not 0.0 <= self.measurement_injection < 1.0:
            raise ValueError(f"measurement_injection must lie in [0, 1), got {self.measurement_injection!r}")
        if self.truncation is not None and not (_number(self.truncation) and 0 < self.truncation < np.inf):
            raise ValueError(f"truncation must be None or a positive number of kernel widths, got {self.truncation!r}")
        lag = self.max_measurement_lag
        if not _count(lag) or not 0 <= lag <= 100:
            raise ValueError(f"max_measurement_lag must be an integer in [0, 100], got {lag!r}")
        for name, least in (("radius", "positive"), ("init_spread", "non-negative")):
            value = getattr(self, name)
            if value is None:
                continue
            values = np.atleast_1d(np.asarray(value, dtype=float))
            if values.ndim != 1 or not np.all(np.isfinite(values) & ((values > 0) if least == "positive" else (values >= 0))):
                raise ValueError(f"{name} must be None or {least} and finite, got {value!r}")
            object.__setattr__(self, name, float(values[0]) if np.ndim(value) == 0 else tuple(values.tolist()))

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, values: dict) -> FilterConfig:
        """A config from a (partial) dict such as ``{"n_particles": 400}``; unknown keys are a ValueError."""
        return cls(**_known(cls, values))

    def replace(self, **changes) -> FilterConfig:
        return dataclasses.replace(self, **_known(type(self), changes))


def _known(cls, values: dict) -> dict:
    known = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(values) - known)
    if unknown:
        raise ValueError(f"unknown {cls.__name__} setting(s) {unknown}; expected some of {sorted(known)}")
    return dict(values)


#: the filter as the paper's Algorithm 1 writes it, with §4's 200 particles
ALGORITHM_1 = FilterConfig(n_particles=200, measurement_injection=0.0, executed_mode="ignored", max_measurement_lag=0)

"""The pipe robot of paper §4 (shared/pipe.py ``PipeRobot``) as a plant: the same episodes, poses and outcomes as the
hexapod's simulator, so the plant service runs either (``python -m services.plant --robot-spec pipe``).

    sim = PipeSim(seed=0)
    state, info = sim.reset(seed=3)                  # state (x, 0, 0): the pose message's x carries the position
    state, reward, terminated, truncated, info = sim.step(pipe.SLOW)   # info["outcome"]: None | "goal" | ...

Outcomes (``shared.messages.OUTCOMES``): the robot inspects a point of interest when it runs at least one step in
the slow mode within ``reach`` of it (``ImitationRun.slowed_at``'s rule). ``goal`` when it reaches the pipe's end
(``end``, past the last point of interest) having inspected every point; ``collision`` — the pipe's failure by
acting — when it is past a point by more than ``reach`` without having inspected it, or reaches the end so;
``help`` when it is commanded HELP; ``timeout`` after ``max_steps`` steps. The position is measured with
Gaussian noise (``sensor_std``) and the dropouts of ``PlantConditions``; latency, occlusion and slip do not apply.
"""

from __future__ import annotations

import numpy as np

from services.plant.sim import PlantConditions
from shared import pipe
from shared.gait import HELP
from shared.robot import PIPE

#: the one course of the pipe robot (a reset names it)
PIPE_COURSE = "pipe"
#: where the pipe ends: past the last default point of interest by twice the inspection reach
DEFAULT_END = 8.0
#: a point is inspected by a slow step within this distance of it (shared/pipe.py ImitationRun.slowed_at)
DEFAULT_REACH = 1.0


class PipeSim:
    """The pipe robot stepped one mode command at a time; the observation is (x, 0, 0) or None (a dropout)."""

    robot_spec = PIPE

    def __init__(self, points=pipe.DEFAULT_POINTS, end: float = DEFAULT_END, reach: float = DEFAULT_REACH,
                 sensor_std: float = 0.05, max_steps: int = 150, seed: int | np.random.Generator | None = None,
                 conditions: PlantConditions = PlantConditions()):
        self.rule = pipe.DemonstratorRule(points=tuple(points))
        if not (np.isfinite(end) and end > max(self.rule.points) + reach and reach > 0):
            raise ValueError(f"the pipe must end past its last point of interest plus the reach ({reach}), got {end}")
        if not (np.isfinite(sensor_std) and sensor_std >= 0):
            raise ValueError(f"sensor_std must be a non-negative number, got {sensor_std!r}")
        if not isinstance(max_steps, int) or max_steps < 1:
            raise ValueError(f"max_steps must be a positive int, got {max_steps!r}")
        self.end, self.reach, self.sensor_std, self.max_steps = float(end), float(reach), float(sensor_std), max_steps
        self.conditions = conditions
        self._rng = np.random.default_rng(seed)
        self._robot = pipe.PipeRobot(seed=self._rng)
        self._outcome: str | None = "none"

    def reset(self, *, seed: int | np.random.Generator | None = None,
              options: dict | None = None) -> tuple[np.ndarray, dict]:
        """Put the robot at the pipe's start (``options["start"]``'s x when given); ``seed`` restarts the stream."""
        options = dict(options or {})
        unknown = sorted(set(options) - {"start"})
        if unknown:
            raise ValueError(f"unknown reset option(s) {unknown}; the only option is 'start'")
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        start = options.get("start")
        x, _ = self._robot.reset(seed=self._rng, options={"start": None if start is None else float(start[0])})
        self._x, self._steps, self._distance, self._outcome = float(x[0]), 0, 0.0, None
        self._inspected: set[float] = set()
        return self._measure(), self._info(measured_seq=0)

    def step(self, mode: int) -> tuple[np.ndarray | None, float, bool, bool, dict]:
        """One ΔT in ``mode`` (FAST or SLOW), or HELP, which ends the run."""
        if self._outcome is not None:
            raise RuntimeError("call reset() before step(), and again after the run ended")
        if int(mode) not in (*PIPE.mode_codes, HELP):
            raise ValueError(f"unknown pipe mode {mode!r}; expected one of {list(PIPE.mode_codes)} or {HELP}")
        self._steps += 1
        if mode == HELP:
            self._outcome = "help"
            return self._transition()
        before = self._x
        self._x = float(self._robot.step(int(mode))[0][0])
        self._distance += abs(self._x - before)
        if mode == pipe.SLOW:
            self._inspected |= {p for p in self.rule.points if abs(self._x - p) <= self.reach}
        passed = [p for p in self.rule.points if self._x > p + self.reach and p not in self._inspected]
        if passed:
            self._outcome, self._missed = "collision", passed[0]
        elif self._x >= self.end:
            self._outcome = "goal"
        elif self._steps >= self.max_steps:
            self._outcome = "timeout"
        return self._transition()

    @property
    def true_pose(self) -> np.ndarray:
        return np.array([self._x, 0.0, 0.0])

    def _measure(self) -> np.ndarray:
        return self.true_pose + np.array([self._rng.normal(0.0, 1.0) * self.sensor_std, 0.0, 0.0])

    def _transition(self) -> tuple[np.ndarray | None, float, bool, bool, dict]:
        measured = self._measure()
        if self.conditions.dropout > 0.0 and self._rng.random() < self.conditions.dropout:
            measured = None
        info = self._info(None if measured is None else self._steps)
        if self._outcome == "collision":
            info["hit"] = f"point of interest {self._missed:g} passed without inspecting it"
        return measured, 0.0, self._outcome in ("goal", "collision", "help"), self._outcome == "timeout", info

    def _info(self, measured_seq: int | None) -> dict:
        return {"true_pose": self.true_pose, "height": "high", "distance": self._distance, "steps": self._steps,
                "outcome": self._outcome, "measured_seq": measured_seq}

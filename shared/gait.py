"""Hexapod gait modes and the nominal kinematics of one tripod gait step (paper §5.1).

    from shared import gait
    code = gait.mode_code("LS")            # 4, the integer used on the wire and as a model label
    gait.is_low(code), gait.turn_of(code)  # (True, 0)
    next_pose = gait.nominal_pose(pose, code, gait.GaitParams())

The mode set is M = {HS, HR, HF, LS, LF, LR, -1}: H/L is the high/low gait, S walks straight,
R turns right (clockwise, θ decreases), F turns left (θ increases) and -1 calls for help (stop).
One command is one tripod step, after which the robot holds still; a height change takes effect
with the step that carries it. Poses are (x, y, θ) in metres and radians, θ wrapped to [−π, π).
"""

from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np

from shared.periodic import wrap_angle

HS, HR, HF, LS, LF, LR = 1, 2, 3, 4, 5, 6
#: the mode code that calls for help (stop and hand over to an operator); never a learned mode
HELP = -1

#: mode code -> name, in the paper's order
MODE_NAMES: dict[int, str] = {HS: "HS", HR: "HR", HF: "HF", LS: "LS", LF: "LF", LR: "LR", HELP: "HELP"}
_CODES_BY_NAME: dict[str, int] = {name: code for code, name in MODE_NAMES.items()}
_CODES_BY_NAME["-1"] = HELP

#: the six walking modes (everything but HELP)
WALK_MODES: tuple[int, ...] = (HS, HR, HF, LS, LF, LR)

HEIGHTS: tuple[str, str] = ("high", "low")


def mode_code(name: str) -> int:
    """Integer code of a mode name ("HS" ... "LR", "HELP" or "-1"), case-insensitive."""
    if not isinstance(name, str) or name.upper() not in _CODES_BY_NAME:
        raise ValueError(f"unknown mode name {name!r}; expected one of {sorted(_CODES_BY_NAME)}")
    return _CODES_BY_NAME[name.upper()]


def check_code(code: int) -> int:
    """Return ``code`` as an int if it is a mode code, else raise ValueError."""
    if isinstance(code, (bool, np.bool_)) or not isinstance(code, (int, np.integer)) or int(code) not in MODE_NAMES:
        raise ValueError(f"unknown mode code {code!r}; expected one of {sorted(MODE_NAMES)}")
    return int(code)


def mode_name(code: int) -> str:
    """Name of a mode code (1 -> "HS", -1 -> "HELP")."""
    return MODE_NAMES[check_code(code)]


def is_low(code: int) -> bool:
    """True for the low-gait walking modes LS, LF, LR."""
    return check_code(code) in (LS, LF, LR)


def height_of(code: int) -> str:
    """"low" or "high" for a walking mode; ValueError for HELP, which has no height."""
    if check_code(code) == HELP:
        raise ValueError("mode HELP (-1) has no gait height; expected a walking mode 1..6")
    return "low" if is_low(code) else "high"


def turn_of(code: int) -> int:
    """Turn direction of a mode: +1 left (θ increases), -1 right, 0 straight or HELP."""
    code = check_code(code)
    if code in (HF, LF):
        return 1
    if code in (HR, LR):
        return -1
    return 0


def walk_mode(height: str, turn: int) -> int:
    """Mode code for a gait height ("high"/"low") and turn direction (+1 left, 0 straight, -1 right)."""
    if height not in HEIGHTS:
        raise ValueError(f"height must be one of {HEIGHTS}, got {height!r}")
    if turn not in (-1, 0, 1):
        raise ValueError(f"turn must be -1 (right), 0 (straight) or +1 (left), got {turn!r}")
    high = {0: HS, -1: HR, 1: HF}
    low = {0: LS, -1: LR, 1: LF}
    return (high if height == "high" else low)[turn]


def nearest_modes(code: int) -> list[int]:
    """The other walking modes, nearest ``code`` first: the same height before the other, then by how many turn steps
    away (straight is one from either turn); ties in mode order."""
    height, turn = height_of(code), turn_of(code)
    others = [mode for mode in WALK_MODES if mode != code]
    return sorted(others, key=lambda mode: (height_of(mode) != height, abs(turn_of(mode) - turn)))


@dataclass(frozen=True)
class GaitParams:
    """Nominal size of one tripod step and the standard deviations of its slip.

    The defaults suit the paper's robot (0.36 m × 0.33 m body, about 4 s per tripod step).
    A turn step rotates by ``turn_angle`` and also advances a little (``turn_advance``);
    the low gait takes shorter strides (``low_stride_scale``). Slip is drawn per step.
    """

    step_length: float = 0.11
    turn_angle: float = math.radians(15.0)
    turn_advance: float = 0.04
    low_stride_scale: float = 0.85
    slip_distance_std: float = 0.008
    slip_heading_std: float = math.radians(1.5)
    slip_lateral_std: float = 0.006
    robot_length: float = 0.36
    robot_width: float = 0.33
    step_duration: float = 4.0

    def __post_init__(self) -> None:
        for name in ("step_length", "turn_angle", "low_stride_scale", "robot_length", "robot_width", "step_duration"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"GaitParams.{name} must be a positive finite number, got {value!r}")
        for name in ("turn_advance", "slip_distance_std", "slip_heading_std", "slip_lateral_std"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ValueError(f"GaitParams.{name} must be a non-negative finite number, got {value!r}")

    @property
    def half_diagonal(self) -> float:
        """Radius of the circle that holds the body at any heading."""
        return 0.5 * math.hypot(self.robot_length, self.robot_width)

    def nominal_step(self, code: int) -> tuple[float, float]:
        """(forward advance in metres, heading change in radians) of one step in walking mode ``code``."""
        turn = turn_of(code)
        if check_code(code) == HELP:
            return 0.0, 0.0
        advance = self.step_length if turn == 0 else self.turn_advance
        if is_low(code):
            advance *= self.low_stride_scale
        return advance, turn * self.turn_angle


def apply_step(pose, forward, lateral, dtheta) -> np.ndarray:
    """Pose after moving ``forward``/``lateral`` in the frame at mid-step heading and turning ``dtheta``.

    Vectorised: ``pose`` may be (3,) or (n, 3) and the increments scalars or (n,) arrays.
    """
    pose = np.asarray(pose, dtype=float)
    x, y, theta = pose[..., 0], pose[..., 1], pose[..., 2]
    mid = theta + 0.5 * np.asarray(dtheta, dtype=float)
    cos_mid, sin_mid = np.cos(mid), np.sin(mid)
    out = np.empty(np.broadcast(x, np.asarray(forward)).shape + (3,))
    out[..., 0] = x + forward * cos_mid - lateral * sin_mid
    out[..., 1] = y + forward * sin_mid + lateral * cos_mid
    out[..., 2] = wrap_angle(theta + dtheta)
    return out


#: where along a step its footprint is checked against the course: where it starts, half-way and where it ends
STEP_FRACTIONS = (0.0, 0.5, 1.0)


def step_poses(pose, codes, params: GaitParams = GaitParams()) -> np.ndarray:
    """(len(codes), len(STEP_FRACTIONS), 3) poses along a slip-free step of each mode from ``pose``."""
    steps = np.array([params.nominal_step(code) for code in codes]).reshape(-1, 2)
    fractions = np.asarray(STEP_FRACTIONS)
    return apply_step(pose, steps[:, :1] * fractions, 0.0, steps[:, 1:] * fractions)


def nominal_pose(pose, code: int, params: GaitParams = GaitParams()) -> np.ndarray:
    """Pose after one slip-free step of mode ``code`` from ``pose`` (HELP leaves it unchanged)."""
    forward, dtheta = params.nominal_step(code)
    return apply_step(pose, forward, 0.0, dtheta)

"""What a policy decides at one pose, whatever its kind."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from shared.gait import HELP

#: the policy kinds, in the order of the paper's Table 1
POLICY_KINDS = ("bayes", "knn", "gmm", "bc")


@dataclass(frozen=True)
class PolicyDecision:
    """What a policy decided at one pose.

    mode          -- command to execute now; -1 calls for help (and ends the policy's episode)
    probabilities -- {mode: p} the policy's belief about the next mode (sums to 1)
    agreement     -- probability of the most likely mode (the filter: share of the particles agreeing)
    mean, spread  -- the state estimate and its spread (baselines: the last measured state, zero spread)
    help_reason   -- why it calls for help: "majority" (too few particles agree), "coverage" (out of the
                     demonstrations, shared/coverage.py), "clearance" (the step would come too close to an
                     obstacle, shared/guard.py), "duration" (longer than the longest demonstration, on a robot
                     without a map), the baselines' own rule ("classifier"); "" otherwise
    """

    mode: int
    probabilities: dict[int, float]
    agreement: float
    mean: tuple[float, ...]
    spread: tuple[float, ...]
    help_reason: str = ""

    @property
    def help(self) -> bool:
        return self.mode == HELP

    @property
    def likeliest(self) -> int:
        """The mode with the largest probability (a walking mode even when ``mode`` is -1)."""
        return max(self.probabilities, key=self.probabilities.__getitem__)


def finite_tuple(values) -> tuple[float, ...]:
    """Finite floats for the wire (a degenerate circular spread can come out NaN: report it as 0)."""
    return tuple(float(v) for v in np.nan_to_num(np.asarray(values, dtype=float), nan=0.0))


def state_vector(state, n_dims: int) -> np.ndarray:
    """``state`` as a finite (n_dims,) float vector; ValueError otherwise."""
    state = np.asarray(state, dtype=float).reshape(-1)
    if state.shape != (n_dims,) or not np.all(np.isfinite(state)):
        raise ValueError(f"a state must be {n_dims} finite numbers, got {state.tolist()}")
    return state

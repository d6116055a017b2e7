"""MountainCar-v0 expert: push along the velocity, with the first push of each step chosen by looking ahead.

From the observed state it simulates the environment's own dynamics (its force, gravity, speed and position
limits, goal) for both pushes, each followed by pushing along the velocity, and takes the push that reaches the
goal in fewer steps. The spec's reward_threshold (−110) is an average over many episodes: from some starts no
policy reaches the goal within 110 steps (bench/RESULTS.md "bench.experts").
"""

from __future__ import annotations

import math

_LEFT, _RIGHT = 0, 2
#: steps simulated ahead (the task's own limit)
_HORIZON = 200


def _steps_to_goal(env, position: float, velocity: float, first: int) -> int:
    """Steps to the goal when pushing ``first`` now and then along the velocity (``_HORIZON + 1``: not within it)."""
    for step in range(_HORIZON):
        push = first if step == 0 else (_RIGHT if velocity > 0.0 else _LEFT)
        velocity += (push - 1) * env.force - math.cos(3.0 * position) * env.gravity
        velocity = min(max(velocity, -env.max_speed), env.max_speed)
        position = min(max(position + velocity, env.min_position), env.max_position)
        if position == env.min_position and velocity < 0.0:
            velocity = 0.0
        if position >= env.goal_position and velocity >= env.goal_velocity:
            return step + 1
    return _HORIZON + 1


def expert(env, observation) -> int:
    """Push left (0) or right (2), whichever reaches the goal sooner; observation (position, velocity)."""
    position, velocity = float(observation[0]), float(observation[1])
    return min((_LEFT, _RIGHT), key=lambda push: _steps_to_goal(env, position, velocity, push))

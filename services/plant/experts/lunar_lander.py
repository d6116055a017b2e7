"""LunarLander-v3 expert (8-dimensional observation, 4 actions): Gymnasium's own scripted lander.

``gymnasium.envs.box2d.lunar_lander.heuristic`` is the environment authors' PD controller of the lander's angle
and hover height, with the call shape every expert here has; it is the expert, not a copy of it.
"""

from __future__ import annotations

from gymnasium.envs.box2d.lunar_lander import heuristic


def expert(env, observation) -> int:
    """Gymnasium's heuristic action for ``observation`` (x, y, vx, vy, angle, angular velocity, leg contacts)."""
    return int(heuristic(env, observation))

"""CartPole-v1 expert: bang-bang on the sign of a discrete LQR law for the cart and pole linearised upright.

The gain comes from the environment's own constants (gravity, masses, pole half-length, time step), so it follows
an environment built with other ones. Success on CartPole is balancing until the step limit (500 steps, return 500
over the spec's threshold 475): services.plant.experts.episode_outcome.
"""

from __future__ import annotations

import functools

import numpy as np
from scipy.linalg import solve_discrete_are

#: LQR weights on (cart position, cart velocity, pole angle, pole angular velocity) and on the force
_STATE_WEIGHTS = (1.0, 1.0, 10.0, 1.0)
_FORCE_WEIGHT = 1.0


@functools.lru_cache(maxsize=8)
def _gain(gravity: float, masscart: float, masspole: float, length: float, tau: float) -> np.ndarray:
    """(4,) LQR gain K of the Euler-discretised dynamics (CartPole's equations linearised at the upright pole)."""
    total = masscart + masspole
    denominator = length * (4.0 / 3.0 - masspole / total)
    # θ'' = (g θ − F / M) / den,  x'' = F / M − m_p l θ'' / M
    A = np.array([[0.0, 1.0, 0.0, 0.0],
                  [0.0, 0.0, -masspole * length * gravity / (denominator * total), 0.0],
                  [0.0, 0.0, 0.0, 1.0],
                  [0.0, 0.0, gravity / denominator, 0.0]])
    B = np.array([0.0, 1.0 / total + masspole * length / (total * total * denominator),
                  0.0, -1.0 / (total * denominator)])
    Ad, Bd = np.eye(4) + tau * A, (tau * B)[:, None]
    Q, R = np.diag(_STATE_WEIGHTS), np.array([[_FORCE_WEIGHT]])
    P = solve_discrete_are(Ad, Bd, Q, R)
    return np.linalg.solve(R + Bd.T @ P @ Bd, Bd.T @ P @ Ad)[0]


def expert(env, observation) -> int:
    """Push right (1) when the LQR force −K·s is positive, else left (0)."""
    gain = _gain(env.gravity, env.masscart, env.masspole, env.length, env.tau)
    return 1 if -gain @ np.asarray(observation, dtype=float) > 0.0 else 0

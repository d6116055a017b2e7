"""Acrobot-v1 expert: the motor at the second joint torques against the first link's swing.

The motor's reaction on the first link is the opposite torque, so torquing against the first link's angular
velocity pushes that link along its swing and pumps energy into it until the tip rises over the bar. The small
share of the second joint's velocity was chosen on seeds 1000–1049 (bench/RESULTS.md "bench.experts").
"""

from __future__ import annotations

#: weight of the second joint's angular velocity in the swing the torque opposes
_SECOND_JOINT_SHARE = -0.1


def expert(env, observation) -> int:
    """Torque −1 (action 0) while the first link swings positive, else +1 (action 2); observation
    (cos θ1, sin θ1, cos θ2, sin θ2, θ1', θ2')."""
    swing = observation[4] + _SECOND_JOINT_SHARE * observation[5]
    return 0 if swing > 0.0 else 2

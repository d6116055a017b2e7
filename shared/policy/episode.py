"""One episode of one policy: the per-episode rule that the policy service and the in-process trial runner share.

    from shared.policy import EpisodePolicy
    episode = EpisodePolicy(policies.make("bayes"), initial_mode=policies.initial_mode, seed=7, course=course)
    decision = episode.on_pose(seq=0, measurement=z, measured_seq=0, mode=gait.HS)   # PolicyDecision or None

The rule:

* the policy starts at the first pose that carries a measurement of where the robot is now (not a late one):
  a pose before it gets no decision, there is nothing to start the estimate from;
* it starts in the mode the robot stands in: the model's initial mode at the episode's first pose (seq 0);
  joined later (a policy that started, or restarted, mid-episode), the mode the pose says was executed last;
* every pose after that is answered: its measurement (None when the step brought none) and its lag, the steps
  between the pose and the measurement it carries (``seq - measured_seq``);
* after a call for help (mode -1) the policy answers no more poses of the episode: the plant ends the run, or
  in a supervised episode the operator drives on.
"""

from __future__ import annotations

from shared.course import Course
from shared.policy.decision import PolicyDecision


class EpisodePolicy:
    """A fresh policy (``TrainedPolicies.make``) driven through one episode by the rule of the module docstring."""

    def __init__(self, policy, *, initial_mode: int, seed: int | None = None, course: Course | None = None):
        self.policy = policy
        self.initial_mode = initial_mode
        self.seed = seed
        self.course = course
        self.started = False
        self.helped = False

    def on_pose(self, *, seq: int, measurement, measured_seq: int | None, mode: int) -> PolicyDecision | None:
        """The decision at pose ``seq`` (``measurement`` None: the step brought none; ``measured_seq``: the pose
        the measurement was taken at; ``mode``: the one the robot executed last), or None when the rule gives
        this pose no decision. ValueError when the policy cannot take the pose (e.g. the robot stands in a mode
        the model does not know)."""
        if self.helped:
            return None
        lag = 0 if measurement is None else seq - measured_seq
        if not self.started:
            if measurement is None or lag:
                return None
            self.policy.reset(measurement, self.initial_mode if seq == 0 else mode, seed=self.seed, course=self.course)
            self.started = True
        decision = self.policy.act(measurement, lag=lag)
        self.helped = decision.help
        return decision

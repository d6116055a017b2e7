"""The imitation policies and the per-episode rule that drives them (paper §3.3 and its baselines).

    from shared.policy import EpisodePolicy, TrainedPolicies
    policies = TrainedPolicies(ModelBundle.from_bytes(blob))     # a model bundle (shared/bundle.py)
    episode = EpisodePolicy(policies.make("bayes"), initial_mode=policies.initial_mode, seed=7, course=course)
    decision = episode.on_pose(seq=k, measurement=z, measured_seq=k, mode=m)   # PolicyDecision or None

Modules, one concept each:

* ``episode`` — ``EpisodePolicy``: when a policy starts in an episode, what each pose gives it, its end at a call
  for help; the policy service (services/policy/service.py) and the trial runner (services/experiment/offline.py)
  both drive policies through it;
* ``bayes`` — ``BayesPolicy``: the particle filter (shared/filter/), the coverage rule and the step guard;
* ``classifiers`` — the KNN, GMM and BC baselines behind the same interface;
* ``config`` — ``BayesConfig``: the Bayesian policy's settings (it composes ``FilterConfig`` and ``GuardConfig``);
* ``decision`` — ``PolicyDecision``, what any policy decides at one pose, and ``POLICY_KINDS``;
* ``trained`` — ``TrainedPolicies``: fresh policies of every kind from one bundle.

Every policy answers ``reset(pose, initial_mode, seed=, course=)`` and ``act(pose, lag=) -> PolicyDecision``.
"""

from shared.policy.bayes import BayesPolicy
from shared.policy.classifiers import ClassifierPolicy, MemoryClassifierPolicy
from shared.policy.config import BayesConfig
from shared.policy.decision import POLICY_KINDS, PolicyDecision
from shared.policy.episode import EpisodePolicy
from shared.policy.trained import TrainedPolicies

__all__ = ["POLICY_KINDS", "BayesConfig", "BayesPolicy", "ClassifierPolicy", "EpisodePolicy",
           "MemoryClassifierPolicy", "PolicyDecision", "TrainedPolicies"]

"""Fresh policies of every kind from one model bundle (the Bayesian model and its fitted baselines)."""

from __future__ import annotations

from dataclasses import dataclass, field

from shared.bundle import ModelBundle
from shared.policy.bayes import BayesPolicy
from shared.policy.classifiers import ClassifierPolicy, MemoryClassifierPolicy
from shared.policy.config import BayesConfig
from shared.policy.decision import POLICY_KINDS
from shared.robot import HEXAPOD


@dataclass(frozen=True)
class TrainedPolicies:
    """The policies of one bundle: ``make(kind)`` a fresh one for an episode."""

    bundle: ModelBundle
    config: BayesConfig = field(default_factory=BayesConfig)

    def make(self, kind: str) -> BayesPolicy | ClassifierPolicy:
        """A fresh policy of ``kind`` (one of ``POLICY_KINDS``)."""
        if kind == "bayes":
            return BayesPolicy(self.bundle.model, self._config_for_robot(), self.bundle.coverage)
        if kind == "knn":
            return ClassifierPolicy(self.bundle.knn, kind)
        if kind == "gmm":
            return ClassifierPolicy(self.bundle.gmm, kind)
        if kind == "bc":
            return MemoryClassifierPolicy(self.bundle.bc, kind)
        raise ValueError(f"unknown policy {kind!r}; expected one of {POLICY_KINDS}")

    def _config_for_robot(self) -> BayesConfig:
        """The config, its measurement model the bundle's robot's when it is left at the default (the hexapod's)
        on a bundle of another robot."""
        robot = self.bundle.robot
        if robot != HEXAPOD and self.config.measurement_std == HEXAPOD.measurement_std:
            return self.config.replace(measurement_std=robot.measurement_std)
        return self.config

    @property
    def initial_mode(self) -> int:
        """The mode the robot is in before its first command: the model's, else its robot description's."""
        return self.bundle.initial_mode

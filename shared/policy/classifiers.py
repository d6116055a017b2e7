"""The paper's baselines behind the policy interface: a pose -> mode classifier (KNN, GMM) and behaviour cloning
(BC), which also looks at the mode it commanded last. They are fitted on the same demonstrations as the Bayesian
model (shared/baselines.py) and have no step guard."""

from __future__ import annotations

import numpy as np

from shared.baselines import BCPolicy, GMMPolicy, KNNPolicy
from shared.course import Course
from shared.gait import HELP, check_code
from shared.policy.decision import PolicyDecision, finite_tuple, state_vector


class ClassifierPolicy:
    """A state -> mode classifier (``KNNPolicy`` or ``GMMPolicy``) behind the policy interface; the state has the
    dimension of the data the classifier was fitted on."""

    def __init__(self, classifier: KNNPolicy | GMMPolicy | BCPolicy, kind: str):
        self.classifier = classifier
        self.kind = kind

    def reset(self, pose, initial_mode: int, seed: int | None = None, course: Course | None = None) -> None:
        """New episode at ``pose``, its last measurement so far. KNN and GMM have no memory: the help latch is
        cleared, ``initial_mode``, ``seed`` and ``course`` are unused."""
        self.pose_ = state_vector(pose, self.classifier.n_features_in_)
        check_code(initial_mode)
        self.helped_: PolicyDecision | None = None

    def act(self, pose=None, lag: int = 0) -> PolicyDecision:
        """The decision at ``pose``; at the last measured pose when None (this step brought no measurement). A
        measurement ``lag`` steps late is taken as it is: a classifier has no model of the moves made since."""
        if not hasattr(self, "helped_"):
            raise ValueError("call reset(pose, initial_mode) before act(pose)")
        if isinstance(lag, bool) or not isinstance(lag, (int, np.integer)) or lag < 0:
            raise ValueError(f"lag must be a non-negative number of steps, got {lag!r}")
        if self.helped_ is not None:
            return self.helped_
        if pose is not None:
            self.pose_ = state_vector(pose, self.classifier.n_features_in_)
        shares, mode = self._classify(self.pose_[None, :])
        probabilities = {int(m): float(p) for m, p in zip(self.classifier.classes_, shares)}
        decision = PolicyDecision(mode, probabilities, float(shares.max()), finite_tuple(self.pose_),
                                  (0.0,) * len(self.pose_), "classifier" if mode == HELP else "")
        if decision.help:
            self.helped_ = decision
        return decision

    def _classify(self, X: np.ndarray) -> tuple[np.ndarray, int]:
        """The classifier's mode probabilities at the one pose in ``X`` (1, d) and the mode it commands there."""
        return self.classifier.predict_proba(X)[0], int(self.classifier.predict(X)[0])


class MemoryClassifierPolicy(ClassifierPolicy):
    """A (pose, previous mode) -> mode classifier (``BCPolicy``) behind the policy interface. Its memory is the
    mode it commanded last, the initial mode after ``reset``; it never calls for help (shared/baselines.py)."""

    def reset(self, pose, initial_mode: int, seed: int | None = None, course: Course | None = None) -> None:
        """New episode at ``pose``, the robot standing in ``initial_mode`` (``seed`` unused: BC draws nothing;
        ``course`` unused: no step guard)."""
        if initial_mode not in self.classifier.previous_modes_:
            raise ValueError(f"initial mode {initial_mode} is none the {self.kind} policy was fitted to follow "
                             f"({self.classifier.previous_modes_.tolist()})")
        super().reset(pose, initial_mode, seed, course)
        self.previous_mode_ = int(initial_mode)

    def _classify(self, X: np.ndarray) -> tuple[np.ndarray, int]:
        shares = self.classifier.predict_proba(X, self.previous_mode_)[0]
        self.previous_mode_ = int(self.classifier.classes_[shares.argmax()])
        return shares, self.previous_mode_

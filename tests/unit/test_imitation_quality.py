"""Closed-loop quality of the Bayesian policy on the hexapod (offline, in-process): guards the measured
settings (services.experiment.offline.TRAINING and BayesConfig) against regressions on one fixed set of
10 demonstrations (demo seed 1). Results vary a lot with the demonstration set: README "Hexapod" gives the
figures over three sets per course."""

from shared.course import Course
from services.experiment import offline
from services.policy.policies import BayesConfig


def goals(course_name: str, config: BayesConfig, training: dict | None = None, trials: int = 6, seed: int = 1) -> int:
    course = Course.load(course_name)
    demos = offline.expert_demonstrations(course, n=10, seed=seed)
    policies = offline.train(demos.pairs, config=config, training=training)
    starts = offline.trial_starts(course, trials, seed=seed, avoid=demos.starts)
    runs = offline.run_trials(lambda: policies.make("bayes"), course, starts, seed=seed)
    return sum(run.outcome == "goal" for run in runs)


def test_bayesian_policy_reaches_the_goal_from_unseen_starts_and_beats_algorithm_1_as_written():
    tuned = goals("default", BayesConfig())  # measured: 6 of 6
    # The same demonstrations with Algorithm 1 as written and the paper's mode model (measured: 3 of 6).
    plain = goals("default", BayesConfig(measurement_injection=0.0, known_commands=False),
                  training={"mode_pooling": 0.0, "nu": 0.01})
    assert tuned >= 5
    assert plain <= tuned - 2

"""Imitation of a Gymnasium task in-process (no Zenoh): its expert's demonstrations, Table 1 and improve rounds on
a ``GymPlant``, through the hexapod's trial code (``offline.expert_demonstrations``, ``offline.run_trials``: the
same rollout and the same ``shared.policy.EpisodePolicy``).

    python -m services.experiment.gym_offline --env MountainCar-v0 --demos 10 --runs 10 --rounds 3 --seed 0

    from services.experiment import gym_offline
    task = gym_offline.GymTask("MountainCar-v0")              # its expert: services.plant.experts.TASKS
    demos = gym_offline.demonstrations(task, n=10, seed=0)
    policies = gym_offline.train(task, demos.pairs)
    rows, trials = gym_offline.table(task, policies, runs=10, seed=0)      # {kind: {success, failure, ...}}
    rounds = gym_offline.improve(task, demos.pairs, rounds=3, runs=10, seed=0)

Training: the hexapod preset's model settings (ν = 1, the pooled mode rule, a kernel on every decision pose, moves
from where the robot is), no periodic dimension (an env's observation carries angles as cos/sin where it has
them) and per-dimension kernel widths ``shared.training.BANDWIDTH_SCALE`` times Scott's rule (with the standard deviation) on the
demonstrated states (``shared.training.demonstration_widths``; the plant service's description of the env takes its
defaults from the same rule, services/plant/gym.py ``robot_spec``). The Bayesian policy's measurement model is as
wide as the plant's observation noise and ``shared.training.MEASUREMENT_SHARE`` of a kernel width on top
(``shared.training.measurement_std_of``); it has no step guard (no map). Trial i of every policy uses the same env seed.

Improve (the in-process twin of ``mimic improve``): a round runs ``runs`` supervised trials of the Bayesian
policy; where it calls for help the expert takes over and drives to the end of the episode, and its steps from
the call on are a new demonstration (an intervention) that the next round's model is trained on, with the
initial demonstrations and every earlier intervention. The kernel widths and the coverage threshold stay learned
from the initial demonstrations (an intervention starts where the policy had already left them: its states would
widen the kernels, and held out it would widen the threshold, by the policy's own excursion), while the
interventions' poses extend what is covered.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from services.experiment import offline
from services.plant.experts import TASKS
from services.plant.gym import EVENT_KIND_OF_OUTCOME, GymOperator, GymPlant, expert_for
from services.plant.sim import PlantConditions, rollout
from shared import gait
from shared.coverage import DemonstrationCoverage
from shared.demos import INTERVENTION, unusable_reason
from shared.policy import POLICY_KINDS, BayesConfig, EpisodePolicy, TrainedPolicies
from shared.robot import GYM_PREFIX, RobotSpec, gym_spec
from shared.training import demonstration_widths, measurement_std_of

#: the seed streams of improve's rounds (each round's trials on their own, never the demonstrations')
ROUND_STREAM = 1000
#: the ``noisy`` stress condition's observation noise: this share of each dimension's demonstrated std
NOISE_SHARE = 0.05
#: the ``sloppy`` stress condition's operator: a random action at this share of its steps
SLOPPY_ACTIONS = 0.2


@dataclass(frozen=True)
class GymCondition:
    """What one stress condition changes on a Gymnasium task (the hexapod's, services/experiment/stress.py, as
    far as they apply: observation noise for mocap noise, lost observations for dropouts, an operator mixing in
    random actions for a sloppy one; the hexapod's slip, start region and occlusion have no counterpart)."""

    description: str
    demos: int | None = None
    noisy: bool = False
    dropout: float = 0.0
    random_actions: float = 0.0


GYM_CONDITIONS: dict[str, GymCondition] = {
    "nominal": GymCondition("nothing changed"),
    "demos3": GymCondition("3 demonstrations", demos=3),
    "noisy": GymCondition(f"observation noise, {NOISE_SHARE:.0%} of each dimension's demonstrated std", noisy=True),
    "dropout20": GymCondition("20 % of observations lost", dropout=0.2),
    "sloppy": GymCondition(f"the expert acts at random at {SLOPPY_ACTIONS:.0%} of its steps",
                           random_actions=SLOPPY_ACTIONS),
}


@dataclass(frozen=True)
class GymTask:
    """A Gymnasium task as a robot: its env, its expert (``module:function`` or ``file.py:function``; default the
    shipped one, ``services.plant.experts.TASKS``), the success return (None: the spec's threshold), the plant's
    observation noise and step limit, and the conditions of its trials."""

    env_id: str
    expert: str | None = None
    success_return: float | None = None
    observation_noise: float | tuple[float, ...] = 0.0
    max_steps: int | None = None
    conditions: PlantConditions = field(default_factory=PlantConditions)

    def plant(self, conditions: PlantConditions | None = None) -> GymPlant:
        return GymPlant(self.env_id, self.success_return, self.observation_noise, self.max_steps,
                        self.conditions if conditions is None else conditions)

    def operator(self, plant: GymPlant, random_actions: float = 0.0) -> GymOperator:
        return GymOperator(plant, expert_for(self.env_id, self.expert), random_actions)


def demonstrations(task: GymTask, n: int, seed: int = 0, random_actions: float = 0.0) -> offline.Demonstrations:
    """``n`` runs of the task's expert on a fault-free plant (it sees the env's exact observation, as the hexapod's
    expert sees the robot); the pairs hold the successful ones."""
    plant = task.plant(PlantConditions())
    return offline.expert_demonstrations(None, n, seed, sim=plant, expert=task.operator(plant, random_actions),
                                         feedback="true")


def training(pairs: Sequence) -> dict:
    """The training request (overrides of the hexapod preset) for demonstrations ``pairs`` of a Gymnasium task:
    the widths of ``shared.training.demonstration_widths``, no periodic dimension, standing in mode 1."""
    return {"bandwidth": demonstration_widths(pairs), "periodic": [], "initial_mode": gait.HS}


def robot(task: GymTask, bandwidth: Sequence[float]) -> RobotSpec:
    """The task's robot description (``shared.robot.gym_spec``) with kernel widths ``bandwidth`` and the
    measurement model of ``bayes_config``: the bundle is fitted for it, as the trainer fits one for the plant
    service's description (services/plant/gym.py ``robot_spec``, the same rules on its expert's runs)."""
    plant = task.plant()
    return gym_spec(task.env_id, plant.n_dims, plant.n_actions, bandwidth,
                    measurement_std_of(bandwidth, task.observation_noise))


def bayes_config(task: GymTask, policies_bandwidth: Sequence[float], **changes) -> BayesConfig:
    """The Bayesian policy's settings on the task: no step guard, the measurement model of
    ``shared.training.measurement_std_of``."""
    return BayesConfig(measurement_std=measurement_std_of(policies_bandwidth, task.observation_noise), guard=None,
                       **changes)


def train(task: GymTask, pairs: Sequence, seed: int = 0, demonstrations: int | None = None,
          **config_changes) -> TrainedPolicies:
    """The policies of a bundle fitted on ``pairs`` as the trainer would (``offline.train``). When only the first
    ``demonstrations`` pairs are demonstrations (the rest takeover segments), the kernel widths and the coverage
    threshold are learned from those alone (``DemonstrationCoverage.fit(held_out=)``); every pair's poses count as
    covered."""
    request = training(pairs[:demonstrations])
    bundle = offline.train(list(pairs), seed=seed, training=request, robot=robot(task, request["bandwidth"])).bundle
    if demonstrations is not None and demonstrations < len(pairs):
        coverage = DemonstrationCoverage(bundle.coverage.bandwidth_, bundle.model.periodic_ or None,
                                         bundle.coverage.start_steps).fit(list(pairs), held_out=demonstrations)
        bundle = dataclasses.replace(bundle, coverage=coverage)
    return TrainedPolicies(bundle, bayes_config(task, request["bandwidth"], **config_changes))


def table(task: GymTask, policies: TrainedPolicies, runs: int, seed: int,
          kinds: Sequence[str] = POLICY_KINDS, conditions: PlantConditions | None = None) -> tuple[dict, dict]:
    """Table 1: ``runs`` trials of each policy kind, trial i on the same env seed for every kind."""
    plant = task.plant(conditions)
    seeds = offline.trial_seeds(seed, runs)
    rows, trials = {}, {}
    for kind in kinds:
        found = offline.run_trials(lambda: policies.make(kind), None, [None] * runs, sim=plant, seeds=seeds,
                                   initial_mode=policies.initial_mode)
        rows[kind], trials[kind] = offline.summarise_gym_trials(found), found
    return rows, trials


def parse_conditions(text: str) -> list[str]:
    """``"nominal,noisy"`` -> ``["nominal", "noisy"]``; ValueError naming the conditions that apply."""
    return offline.subset_of(text, GYM_CONDITIONS, "a Gymnasium robot's conditions")


def stress(task: GymTask, conditions: Sequence[str], runs: int = 10, demos: int = 10, seed: int = 0,
           kinds: Sequence[str] = POLICY_KINDS, progress=lambda line: None) -> dict:
    """Table 1 under each of ``conditions`` (``GYM_CONDITIONS``) and the expert's trials through the same faults
    (``expert``, last; it acts on the last observation it had when one is lost), trial i of every row on the same
    env seed; the JSON of ``mimic stress`` with the Gymnasium outcomes. The demonstrations are fault-free, as the
    hexapod's are; the Bayesian policy's measurement model includes the condition's observation noise."""
    nominal = demonstrations(task, demos, seed)
    if not nominal.pairs:
        raise RuntimeError(f"no demonstration of {task.env_id} succeeded")
    spread = np.std(np.concatenate([states for states, _ in nominal.pairs]), axis=0)
    fitted: dict = {}
    table_rows, trials = {}, {}
    for name in conditions:
        condition = GYM_CONDITIONS[name]
        key = (condition.demos or demos, condition.random_actions)
        if key not in fitted:
            shown = nominal if key == (demos, 0.0) else demonstrations(task, key[0], seed, condition.random_actions)
            if not shown.pairs:
                raise RuntimeError(f"no demonstration of {name!r} on {task.env_id} succeeded")
            progress(f"{name}: fitting on {len(shown.pairs)} of {key[0]} demonstrations")
            fitted[key] = train(task, shown.pairs, seed=seed)
        faulty = dataclasses.replace(task, observation_noise=tuple(NOISE_SHARE * spread) if condition.noisy else 0.0,
                                     conditions=PlantConditions(dropout=condition.dropout))
        bundle = fitted[key].bundle
        policies = TrainedPolicies(bundle, bayes_config(faulty, bundle.params["bandwidth"]))
        rows, found = table(faulty, policies, runs, seed, kinds)
        plant = faulty.plant()
        found[offline.EXPERT] = offline.expert_trials(None, [None] * runs, seeds=offline.trial_seeds(seed, runs),
                                                      sim=plant, expert=faulty.operator(plant, condition.random_actions))
        rows[offline.EXPERT] = offline.summarise_gym_trials(found[offline.EXPERT])
        for kind, row in rows.items():
            progress(f"{name} {kind}: {row['success']}/{row['failure']}/{row['help']}/{row['timeout']} "
                     "(success/failure/help/timeout)")
        table_rows[name] = rows
        trials[name] = {kind: [t.to_dict() for t in runs_of] for kind, runs_of in found.items()}
    return {"course": task.env_id, "robot_spec": GYM_PREFIX + task.env_id, "runs": runs, "demos": demos, "seed": seed,
            "conditions": table_rows, "trials": trials}


def supervised_trial(plant: GymPlant, policies: TrainedPolicies, operator: GymOperator, seed: int) -> dict:
    """One supervised episode: the Bayesian policy drives through the episode rule; at its call for help the
    operator drives on to the end. Its outcome, where the operator took over, and the operator's segment (the
    states it saw and the modes it commanded) as a demonstration pair."""
    episode = EpisodePolicy(policies.make("bayes"), initial_mode=policies.initial_mode, seed=seed, course=None)
    state = {"executed": policies.initial_mode, "seq": 0, "takeover": None, "reason": None}
    latency = plant.conditions.latency_steps

    def act(measured, height) -> int:
        seq = state["seq"]
        state["seq"] += 1
        if state["takeover"] is None:
            measured_seq = None if measured is None else max(seq - latency, 0)
            decision = episode.on_pose(seq=seq, measurement=measured, measured_seq=measured_seq,
                                       mode=state["executed"])
            if decision is not None and not decision.help:
                state["executed"] = decision.mode
                return decision.mode
            state["takeover"], state["reason"] = seq, None if decision is None else decision.help_reason
        state["executed"] = operator.act(plant.true_pose, height)  # the operator watches the robot
        return state["executed"]

    operator.reset(seed=seed)
    run = rollout(plant, act, seed=seed, feedback="measured")
    k = state["takeover"]
    segment = None if k is None else (run.measured_poses[k:-1], run.modes[k:])
    return {"outcome": run.outcome, "takeover_seq": k, "help_reason": state["reason"], "steps": len(run.modes),
            "operator_steps": 0 if k is None else len(run.modes) - k, "return": run.episode_return,
            "segment": segment}


def usable_takeover(trial: dict) -> bool:
    """Whether a supervised trial's takeover segment may be learned from: the trainer's rule for an intervention
    (``shared.demos.unusable_reason``: the operator reached the goal, driving at least ``MIN_STEPS``), the
    Gymnasium outcome read as the plant service's event (``EVENT_KIND_OF_OUTCOME``: a success is the goal)."""
    return unusable_reason(True, str(EVENT_KIND_OF_OUTCOME[trial["outcome"]]), len(trial["segment"][1]),
                           INTERVENTION) is None


def improve(task: GymTask, pairs: Sequence, rounds: int = 3, runs: int = 10, seed: int = 0,
            progress=lambda line: None) -> list[dict]:
    """Round 0 trains on ``pairs`` and runs ``runs`` supervised trials; each later round retrains on ``pairs`` and
    every intervention so far. A row per round: autonomous successes, help calls, failures by acting, timeouts,
    operator steps."""
    plant = task.plant()
    operator = task.operator(plant)
    learned, rows = list(pairs), []
    for number in range(rounds + 1):
        policies = train(task, learned, seed=seed, demonstrations=len(pairs))
        trials = [supervised_trial(plant, policies, operator, trial_seed)
                  for trial_seed in offline.trial_seeds(seed + ROUND_STREAM * (number + 1), runs)]
        taught = [t["segment"] for t in trials if t["segment"] is not None and usable_takeover(t)]
        rows.append({
            "round": number, "demonstrations": len(learned),
            "autonomous_success": sum(t["outcome"] == "success" and t["takeover_seq"] is None for t in trials),
            "help": sum(t["takeover_seq"] is not None for t in trials),
            "failure": sum(t["outcome"] == "failure" and t["takeover_seq"] is None for t in trials),
            "timeout": sum(t["outcome"] == "timeout" and t["takeover_seq"] is None for t in trials),
            "operator_failure": sum(t["outcome"] != "success" and t["takeover_seq"] is not None for t in trials),
            "operator_steps": sum(t["operator_steps"] for t in trials), "trials": runs,
            "help_reasons": dict(Counter(t["help_reason"] for t in trials if t["takeover_seq"] is not None)),
        })
        progress(f"round {number}: {json.dumps(rows[-1])}")
        learned += taught
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m services.experiment.gym_offline", description=__doc__.split("\n")[0])
    parser.add_argument("--env", required=True, help="a Gymnasium env id with Discrete actions and a Box observation")
    parser.add_argument("--expert", help="module:function or path/to/file.py:function (default: the shipped one)")
    parser.add_argument("--success-return", type=float, help="default: the env spec's reward_threshold")
    parser.add_argument("--demos", type=int, default=10)
    parser.add_argument("--runs", type=int, default=10)
    parser.add_argument("--rounds", type=int, default=3, help="improve rounds after round 0 (0: no improve)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, help="write the result as JSON here")
    args = parser.parse_args(argv)
    clock = time.monotonic()
    task = GymTask(args.env, args.expert, args.success_return)

    def say(line: str) -> None:
        print(f"[{time.monotonic() - clock:6.1f} s] {line}", flush=True)

    demos = demonstrations(task, args.demos, args.seed)
    say(f"{args.demos} demonstrations of {args.env}: {demos.outcomes.count('success')} successful")
    policies = train(task, demos.pairs, seed=args.seed)
    say("trained")
    rows, _ = table(task, policies, args.runs, args.seed)
    for kind, row in rows.items():
        say(f"{kind}: {json.dumps(row)}")
    improved = improve(task, demos.pairs, args.rounds, args.runs, args.seed, progress=say) if args.rounds else []
    result = {"env": args.env, "expert": task.expert or TASKS.get(args.env), "seed": args.seed, "demos": args.demos,
              "runs": args.runs, "table": rows, "improve": improved, "seconds": round(time.monotonic() - clock, 1)}
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())

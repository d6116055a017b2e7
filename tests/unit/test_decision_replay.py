"""The decisions of today's policies equal the ones recorded before the policy core moved (tests/data/replay/).

Each recorded trial is replayed input by input through the episode rule (``shared.policy.EpisodePolicy``) and a
fresh policy of its kind from the recorded bundle, as the policy service and the trial runner drive it; every
decision (mode, help reason, majority share, mode probabilities) must be the recorded one. The data was written by
``tests/data/replay/record.py`` on main 3fe4ccf; ``default-slip``, ``long-mocap5x`` and ``west-slip`` again on
branch safe for issue #32 (the step guard's directional, per-gait, noise-aware margin changes their Bayesian
decisions on purpose).
"""

from __future__ import annotations

from pathlib import Path

import msgpack
import pytest

from services.courses import load_course
from shared.policy import EpisodePolicy, TrainedPolicies
from shared.bundle import ModelBundle

REPLAY = Path(__file__).resolve().parents[1] / "data" / "replay"
ROOT = Path(__file__).resolve().parents[2]
SCENARIOS = sorted(path.stem for path in REPLAY.glob("*.msgpack"))


def _load(name: str) -> dict:
    return msgpack.unpackb((REPLAY / f"{name}.msgpack").read_bytes(), raw=False, strict_map_key=False)


def _course(name: str):
    return load_course(ROOT / name if name.endswith(".toml") else name)


def test_every_scenario_is_there():
    assert len(SCENARIOS) >= 8


@pytest.mark.parametrize("name", SCENARIOS)
def test_replayed_decisions_equal_the_recorded_ones(name):
    data = _load(name)
    course = _course(data["course"])
    policies = TrainedPolicies(ModelBundle.from_bytes(data["bundle"]))
    for number, trial in enumerate(data["trials"]):
        episode = EpisodePolicy(policies.make(trial["policy"]), initial_mode=data["initial_mode"],
                                seed=trial["seed"], course=course)
        replayed, executed = [], data["initial_mode"]
        for seq, pose in enumerate(trial["inputs"]):
            measured_seq = None if pose is None else max(seq - trial["lag"], 0)
            decision = episode.on_pose(seq=seq, measurement=pose, measured_seq=measured_seq, mode=executed)
            executed = decision.mode
            replayed.append([decision.mode, decision.help_reason, decision.agreement,
                             sorted(decision.probabilities.items())])
        recorded = [[m, r, share, [tuple(p) for p in probs]] for m, r, share, probs in trial["decisions"]]
        assert replayed == recorded, f"{name} trial {number} ({trial['policy']}, seed {trial['seed']}) differs"

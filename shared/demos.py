"""Demonstrations as the models learn them, from the plant's own account of each step; the "usable" rule.

    from shared import demos
    demo = demos.from_poses(poses)         # the Pose messages of one episode, in any order, re-publications included
    demo.Z, demo.C, demo.previous_mode     # (n, 3) poses, (n,) modes, the mode before C[0]
    demos.unusable_reason(complete=True, outcome="goal", steps=len(demo.C))   # None: a training job may use it
    demos.kind_of(demo)                    # "demonstration", "intervention" or "trial": who drove it
    demos.operator_segment(demo, takeover_seq)   # what an intervention teaches: the operator's part
    demos.drop_duplicates([demos.Candidate(id, course, seed, digest), ...])   # kept ids, {dropped id: why}
    demos.next_seeds(recorded_seeds, 10)   # the seeds of the next 10 demonstrations of a course

Following paper §2.1 a demonstration is the sequence of pairs (z_t, m_t). Each Pose message says which mode the
robot executed to reach it (shared/messages.py), so pose seq t+1 gives the mode commanded at pose t: ``C[t]`` is
the mode that drove ``Z[t] -> Z[t+1]``, and ``previous_mode`` (the reset pose's standing mode) is C[-1]. Only
executed steps count, whatever else was sent: a command the plant ignored (an answer to an old pose, to another
episode) drove nothing. A HELP step ends the run and is not part of the demonstration. The final pose has no
command after it and is not in Z (the models' indexing convention, shared/models.py).
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from shared import messages
from shared.gait import HELP
from shared.robot import HEXAPOD, RobotSpec

#: the plant's terminal event of a successful run
SUCCESS_OUTCOME = "goal"
#: fewest commanded steps a training job uses from one demonstration
MIN_STEPS = 2
#: what a recorded episode is, by who drove it: the operator throughout; a policy, then the operator after the
#: policy's call for help (a supervised episode's takeover); a policy throughout
DEMONSTRATION, INTERVENTION, TRIAL = "demonstration", "intervention", "trial"


@dataclass(frozen=True)
class Demonstration:
    """One episode's training sequence."""

    robot: str
    episode: str
    #: poses the commands were issued at, (n, 3) = (x, y, θ); NaN rows: steps without a measurement
    Z: np.ndarray
    #: the executed modes, (n,); C[t] drove Z[t] -> Z[t+1]
    C: np.ndarray
    #: the mode the robot stood in before C[0] (C[-1])
    previous_mode: int
    #: who commanded each step, (n,) ("operator" or "policy")
    sources: tuple[str, ...]


def from_poses(poses: Iterable[messages.Pose], robot_spec: RobotSpec = HEXAPOD) -> Demonstration:
    """The demonstration told by one episode's poses of ``robot_spec``; ValueError when they mix robots or
    episodes, or when a step's status is missing (a gap would pair a pose with a move it did not make). A step whose
    measurement never arrived is a NaN row of Z; a late measurement (latency) fills the row of the step it was taken
    at. Z holds the robot's state (``RobotSpec.state_of_pose``)."""
    by_seq: dict[int, messages.Pose] = {}
    for pose in poses:
        by_seq.setdefault(pose.seq, pose)
    if not by_seq:
        raise ValueError("no pose recorded")
    ordered = [by_seq[seq] for seq in sorted(by_seq)]
    robots = sorted({pose.robot for pose in ordered})
    episodes = sorted({pose.episode for pose in ordered})
    if len(robots) > 1 or len(episodes) > 1:
        raise ValueError(f"poses of several robots {robots} or episodes {episodes}: one demonstration holds one of each")
    missing = sorted(set(range(ordered[-1].seq + 1)) - set(by_seq))
    if missing:
        shown = ", ".join(map(str, missing[:5])) + (", ..." if len(missing) > 5 else "")
        raise ValueError(f"poses {shown} of episode {episodes[0]} are missing ({len(missing)} of {len(ordered) + len(missing)})")
    steps = ordered[1:]
    if steps and steps[-1].mode == HELP:  # the call for help ended the run: no move, not a demonstrated mode
        steps = steps[:-1]
    Z = np.full((len(steps), robot_spec.n_dims), np.nan)
    for pose in ordered:
        if pose.measured and pose.measured_seq < len(steps):
            Z[pose.measured_seq] = robot_spec.state_of_pose(pose.measurement, pose.state)
    return Demonstration(
        robot=robots[0],
        episode=episodes[0],
        Z=Z,
        C=np.array([pose.mode for pose in steps], dtype=int),
        previous_mode=ordered[0].mode,
        sources=tuple(pose.source for pose in steps),
    )


#: metres a recorded pose may lie beyond its course's geometry (a measurement near a wall, noise) before the file
#: is taken for corrupt
BOUNDS_MARGIN = 0.5


def outside(demo: Demonstration, bounds: tuple[float, float, float, float]) -> str | None:
    """Why ``demo`` cannot be a recording of a run within ``bounds`` (xmin, ymin, xmax, ymax), widened by
    ``BOUNDS_MARGIN``: the first measured pose outside them; None when every one is inside."""
    xmin, ymin, xmax, ymax = bounds
    measured = ~np.isnan(demo.Z).any(axis=1)
    x, y = demo.Z[:, 0], demo.Z[:, 1]
    bad = measured & ((x < xmin - BOUNDS_MARGIN) | (x > xmax + BOUNDS_MARGIN) | (y < ymin - BOUNDS_MARGIN)
                      | (y > ymax + BOUNDS_MARGIN))
    if not bad.any():
        return None
    t = int(np.flatnonzero(bad)[0])
    return (f"pose {t} at ({x[t]:.6g}, {y[t]:.6g}) lies outside the course (x in [{xmin:g}, {xmax:g}], y in "
            f"[{ymin:g}, {ymax:g}], {BOUNDS_MARGIN} m margin): {int(bad.sum())} such pose(s)")


def kind_of(demo: Demonstration) -> str:
    """DEMONSTRATION, INTERVENTION or TRIAL, from who commanded each executed step."""
    if "policy" not in demo.sources:
        return DEMONSTRATION
    return INTERVENTION if "operator" in demo.sources else TRIAL


def operator_segment(demo: Demonstration, takeover_seq: int) -> Demonstration:
    """The part of a supervised episode the operator drove, from the takeover pose on, as a demonstration.

    The pairing convention holds at the boundary: the operator's first command was decided at the takeover pose
    after the mode the policy executed into it. So for a takeover after step 0 the segment starts one row early,
    with that row's pose left unmeasured (NaN: neither its decision nor its move is learned) and its mode the
    policy's last; the models then learn the operator's first decision with the right previous mode."""
    if not 0 <= takeover_seq <= len(demo.C):
        raise ValueError(f"takeover pose {takeover_seq} is not a pose of episode {demo.episode} ({len(demo.C)} steps)")
    if takeover_seq == 0:
        return demo
    start = takeover_seq - 1
    Z = demo.Z[start:].copy()
    Z[0] = np.nan
    previous = demo.previous_mode if start == 0 else int(demo.C[start - 1])
    return Demonstration(demo.robot, demo.episode, Z, demo.C[start:].copy(), previous, demo.sources[start:])


def unusable_reason(complete: bool, outcome: str, steps: int, kind: str = DEMONSTRATION) -> str | None:
    """Why a recorded episode may not train a model by default, or None when it may: it ended cleanly, reached
    the goal (the paper learns from successful demonstrations), an operator drove at least ``MIN_STEPS`` steps
    of it (``steps``: those of its training sequence), and it is not a policy's own trial."""
    if kind == TRIAL:
        return "a policy trial: the operator drove no step"
    if not complete:
        return "incomplete: no clean end was recorded"
    if outcome != SUCCESS_OUTCOME:
        return f"outcome {outcome!r}, not {SUCCESS_OUTCOME!r}"
    if steps < MIN_STEPS:
        return f"{steps} step(s), fewer than {MIN_STEPS}"
    return None


def training_digest(Z: np.ndarray, C: np.ndarray, previous_mode: int | None) -> str:
    """A fingerprint of what a training job learns from one recording (its poses, modes and the mode before the
    first): two recordings with the same digest teach exactly the same thing (a seed recorded twice)."""
    h = hashlib.blake2b(digest_size=16)
    for array in (np.ascontiguousarray(Z, dtype="<f8"), np.ascontiguousarray(C, dtype="<i8")):
        h.update(str(array.shape).encode())
        h.update(array.tobytes())
    h.update(str(previous_mode).encode())
    return h.hexdigest()


@dataclass(frozen=True)
class Candidate:
    """What deduplication looks at of one recording: its id, the plant's course and seed, its training digest and
    who drove it (``kind_of``)."""

    id: str
    course: str
    seed: int | None
    digest: str | None
    kind: str = DEMONSTRATION


def drop_duplicates(candidates: Iterable[Candidate]) -> tuple[list[str], dict[str, str]]:
    """The ids to train on, in order, and ``{id: why}`` of those dropped: a recording whose training sequence is
    identical to an earlier one's, or a demonstration whose (course, seed) an earlier demonstration had (the plant
    and the expert are deterministic per seed, so it can only repeat it; a supervised episode starts where it was
    told, so its seed alone does not make it a repeat). The first of each is kept: a held-out demonstration with an
    identical twin has distance 0 to the others, which makes the coverage threshold (shared/coverage.py) 0."""
    kept: list[str] = []
    dropped: dict[str, str] = {}
    by_digest: dict[str, str] = {}
    by_seed: dict[tuple[str, int], str] = {}
    for candidate in candidates:
        twin = by_digest.get(candidate.digest) if candidate.digest is not None else None
        if twin is not None:
            dropped[candidate.id] = f"identical to {twin} (the same training sequence)"
            continue
        seeded = ((candidate.course, candidate.seed) if candidate.seed is not None and candidate.kind == DEMONSTRATION
                  else None)
        if seeded in by_seed:
            dropped[candidate.id] = f"course {candidate.course!r} seed {candidate.seed} repeats {by_seed[seeded]}"
            continue
        kept.append(candidate.id)
        if candidate.digest is not None:
            by_digest[candidate.digest] = candidate.id
        if seeded is not None:
            by_seed[seeded] = candidate.id
    return kept, dropped


def next_seeds(recorded: Iterable[int], count: int, at_least: int = 0) -> list[int]:
    """``count`` consecutive plant seeds after the highest of ``recorded`` (and from ``at_least`` on): seeds a
    course has not been demonstrated with, so a new recording never repeats an earlier one."""
    start = max([at_least, *(seed + 1 for seed in recorded)])
    return list(range(start, start + count))

"""Figures of the experiment (matplotlib, Agg): every trial's path per policy, and one Bayesian run's particles
and mode probabilities along its path (the paper's Fig. 8).

    from services.experiment import figures
    figures.trajectories(course, {"bayes": trials, ...}, "out/trajectories.png")
    figures.belief_along_path(course, trial, "out/bayes_particles.png")   # trial.particles must be recorded
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from services import plots  # noqa: E402
from services.experiment.offline import Trial  # noqa: E402
from shared import gait  # noqa: E402
from shared.course import Course  # noqa: E402

POLICY_TITLES = {"bayes": "Bayesian (particle filter)", "knn": "KNN", "gmm": "GMM", "bc": "Behaviour cloning"}


def _save(fig, path: str | Path) -> str:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return str(path)


def trajectories(course: Course, trials_by_policy: Mapping[str, Sequence[Trial]], path: str | Path) -> str:
    """One panel per policy: the course and every trial's measured path, coloured by gait height."""
    kinds = list(trials_by_policy)
    fig, axes = plt.subplots(1, len(kinds), figsize=(6.0 * len(kinds), 4.8), layout="constrained", squeeze=False)
    for ax, kind in zip(axes[0], kinds):
        trials = trials_by_policy[kind]
        plots.plot_course(ax, course)
        plots.plot_trajectories(ax, [t.poses for t in trials], [t.heights for t in trials], [t.outcome for t in trials])
        successes = sum(t.outcome == "goal" for t in trials)
        ax.set_title(f"{POLICY_TITLES.get(kind, kind)}: {successes}/{len(trials)} reached the goal")
    return _save(fig, path)


def belief_along_path(course: Course, trial: Trial, path: str | Path, every: int = 3, note: str = "",
                      help_threshold: float | None = None) -> str:
    """Left: the path with the particle cloud every ``every`` decisions; right: p(next mode) per decision, the
    share of the particles behind the majority and (if given) the help threshold."""
    if not trial.particles:
        raise ValueError("the trial holds no particles (only the Bayesian policy records them)")
    fig, (ax_path, ax_modes) = plt.subplots(1, 2, figsize=(13.0, 4.8), layout="constrained",
                                            gridspec_kw={"width_ratios": [1.3, 1.0]})
    plots.plot_course(ax_path, course)
    colours = plt.get_cmap("viridis")(np.linspace(0.0, 1.0, len(trial.particles)))
    for k in range(0, len(trial.particles), every):
        cloud = trial.particles[k]
        ax_path.scatter(cloud[:, 0], cloud[:, 1], s=1.5, color=colours[k], alpha=0.35, lw=0)
    plots.plot_trajectories(ax_path, [trial.poses], [trial.heights], [trial.outcome])
    ax_path.set_title(f"particles (predicted next pose) every {every} steps\noutcome: {trial.outcome}{note}",
                      fontsize="medium")

    modes = sorted({m for d in trial.decisions for m in d.probabilities})
    P = np.array([[d.probabilities.get(m, 0.0) for m in modes] for d in trial.decisions])
    steps = np.arange(len(P))
    ax_modes.stackplot(steps, P.T, labels=[gait.mode_name(m) for m in modes], alpha=0.85)
    ax_modes.plot(steps, [d.majority for d in trial.decisions], color="black", lw=1.0, label="majority share")
    if help_threshold is not None:
        ax_modes.axhline(help_threshold, color="red", ls="--", lw=0.8, label="help threshold")
    ax_modes.set_xlim(0, max(len(P) - 1, 1))
    ax_modes.set_ylim(0, 1)
    ax_modes.set_xlabel("decision (gait step)")
    ax_modes.set_ylabel("p(next mode | measurements)")
    ax_modes.legend(loc="upper right", fontsize=7, ncol=2)
    ax_modes.set_title("mode probabilities (Eq. 6)")
    return _save(fig, path)


OUTCOME_COLOURS = {"success": "#2e7d32", "help": "#f9a825", "collision": "#c62828", "timeout": "#757575"}


def stress_outcomes(result: dict, path: str | Path) -> str:
    """Stacked bars of success, call for help, collision and timeout per policy, one group per condition."""
    conditions = list(result["conditions"])
    kinds = list(result["conditions"][conditions[0]])
    width = 0.8 / len(kinds)
    fig, ax = plt.subplots(figsize=(max(6.0, 1.6 * len(conditions)), 4.2), layout="constrained")
    for j, kind in enumerate(kinds):
        x = np.arange(len(conditions)) + (j - (len(kinds) - 1) / 2) * width
        bottom = np.zeros(len(conditions))
        for outcome, colour in OUTCOME_COLOURS.items():
            counts = np.array([result["conditions"][c][kind][outcome] for c in conditions], dtype=float)
            ax.bar(x, counts, width * 0.92, bottom=bottom, color=colour, edgecolor="white", linewidth=0.5,
                   label=outcome if j == 0 else None)
            bottom += counts
        for xi in x:
            ax.text(xi, -0.04 * result["runs"], kind, ha="center", va="top", fontsize=7, rotation=90)
    ax.set_xticks(np.arange(len(conditions)), conditions)
    ax.tick_params(axis="x", pad=28)
    ax.set_ylabel(f"trials (of {result['runs']})")
    ax.set_ylim(0, result["runs"] * 1.05)
    ax.set_title(f"stress conditions on {result['course']!r}: {result['demos']} demonstrations, seed {result['seed']}")
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.22), ncol=4, frameon=False)
    return _save(fig, path)


def learning_curve(course: str, rounds: Sequence[dict], fresh: Sequence[dict] | None, path: str | Path) -> str:
    """Autonomous successes and operator steps per round of ``mimic improve`` (and of the fresh-demonstration
    comparison, dashed, when there is one)."""
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(6.0, 5.0), sharex=True, layout="constrained")
    for rows, style, label in ((rounds, "-o", "takeovers"), (fresh or (), "--s", "fresh demonstrations")):
        if not rows:
            continue
        x = [row["round"] for row in rows]
        top.plot(x, [row["autonomous_success"] for row in rows], style, label=label)
        bottom.plot(x, [row["operator_steps"] for row in rows], style, label=label)
    trials = max(row["trials"] for row in rounds)
    top.set_ylim(-0.3, trials + 0.3)
    top.set_ylabel(f"autonomous successes (of {trials})")
    bottom.set_ylabel("operator steps in the trials")
    bottom.set_xlabel("round")
    bottom.set_xticks([row["round"] for row in rounds])
    top.set_title(f"learning from help calls on {course!r}")
    top.legend(frameon=False)
    return _save(fig, path)

"""Figures of the experiment (matplotlib, Agg): every trial's path per policy, and one Bayesian run's particles
and mode probabilities along its path (the paper's Fig. 8).

    from services.experiment import figures
    figures.trajectories(course, {"bayes": trials, ...}, "out/trajectories.png")
    figures.belief_along_path(course, trial, "out/bayes_particles.png")   # trial.particles must be recorded
    figures.sweep_failure_rates(sweep.pooled(cells), "out/sweep/failure.png")
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.cm import ScalarMappable  # noqa: E402
from matplotlib.colors import ListedColormap, Normalize  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402
from matplotlib.ticker import MaxNLocator  # noqa: E402

from services import plots  # noqa: E402
from services.experiment.offline import Trial  # noqa: E402
from shared import gait  # noqa: E402
from shared.course import Course  # noqa: E402
from shared.messages import OUTCOME_COLUMNS  # noqa: E402

POLICY_TITLES = {"bayes": "Bayesian (particle filter)", "knn": "KNN", "gmm": "GMM", "bc": "Behaviour cloning"}


def _save(fig, path: str | Path) -> str:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return str(path)


def _grid(n: int, panel_aspect: float, target: float = 4 / 3) -> tuple[int, int]:
    """(rows, columns) for ``n`` panels of width/height ``panel_aspect`` whose whole is closest to ``target``."""
    shapes = [(math.ceil(n / cols), cols) for cols in range(1, n + 1)]
    return min(shapes, key=lambda rc: abs(math.log(rc[1] * panel_aspect / rc[0] / target)))


def trajectories(course: Course, trials_by_policy: Mapping[str, Sequence[Trial]], path: str | Path) -> str:
    """One panel per policy on a grid: the course and every trial's measured path, coloured by gait height and
    ending in its outcome's marker (goal, collision, help, timeout); one legend for all panels, below them."""
    kinds = list(trials_by_policy)
    xmin, ymin, xmax, ymax = course.bounds
    panel_width = 5.5
    panel_height = panel_width * (ymax - ymin + 0.2) / (xmax - xmin + 0.2) + 0.5  # + title and axis labels
    rows, cols = _grid(len(kinds), panel_width / panel_height)
    fig, axes = plt.subplots(rows, cols, figsize=(panel_width * cols, panel_height * rows + 0.6),
                             layout="constrained", squeeze=False)
    outcomes: list[str] = []
    for ax, kind in zip(axes.flat, kinds):
        trials = trials_by_policy[kind]
        plots.plot_course(ax, course, legend=False)
        plots.plot_trajectories(ax, [t.poses for t in trials], [t.heights for t in trials],
                                [t.outcome for t in trials], legend=False)
        outcomes += [t.outcome for t in trials]
        ax.set_title(f"{POLICY_TITLES.get(kind, kind)}: {_tally([t.outcome for t in trials])}", fontsize="medium")
    for ax in axes.flat[len(kinds):]:
        ax.remove()
    handles = plots.course_handles() + plots.trajectory_handles(outcomes)
    fig.legend(handles=handles, loc="outside lower center", ncol=min(len(handles), 6), fontsize=8, frameon=False)
    return _save(fig, path)


def _tally(outcomes: Sequence[str]) -> str:
    """``7/10 goal, 2 collision, 1 help``."""
    counts = [(o, outcomes.count(o)) for o in plots.OUTCOME_MARKERS if o != "goal" and o in outcomes]
    return ", ".join([f"{outcomes.count('goal')}/{len(outcomes)} goal"] + [f"{n} {o}" for o, n in counts])


#: why a policy called for help (``PolicyDecision.help_reason``), in words
HELP_RULES = {
    "majority": "too few particles agree on the next mode",
    "coverage": "out of the demonstrations (coverage)",
    "clearance": "the next step would come too close to an obstacle (guard)",
    "duration": "longer than the longest demonstration (no map)",
    "classifier": "the baseline's own rule",
}


def belief_along_path(course: Course, trial: Trial, path: str | Path, every: int = 3, note: str = "",
                      help_threshold: float | None = None) -> str:
    """The paper's Fig. 8. Left: the course, the measured path (coloured by gait height, ending in its outcome's
    marker) and the particle cloud after every ``every``-th decision, shaded by decision (colour bar). Right:
    p(next mode) per decision drawn as steps (a decision holds until the next), each mode named and in its gait
    height's colours, the share of the particles behind the majority and (if given) the help threshold; the
    decision that called for help is marked with the rule that fired. Legends sit below the panels."""
    if not trial.particles:
        raise ValueError("the trial holds no particles (only the Bayesian policy records them)")
    fig, (ax_path, ax_modes) = plt.subplots(1, 2, figsize=(13.0, 6.2), layout="constrained",
                                            gridspec_kw={"width_ratios": [1.3, 1.0]})
    helped = next((k for k, d in enumerate(trial.decisions) if d.help), None)
    rule = ""
    if helped is not None:
        reason = trial.decisions[helped].help_reason
        rule = f"{reason}: {HELP_RULES[reason]}" if reason in HELP_RULES else (reason or "no reason recorded")

    plots.plot_course(ax_path, course, legend=False)
    n = len(trial.particles)
    shades = ListedColormap(plt.get_cmap("Greys")(np.linspace(0.3, 1.0, 256)))
    norm = Normalize(0, max(n - 1, 1))
    for k in range(0, n, every):
        cloud = trial.particles[k]
        ax_path.scatter(cloud[:, 0], cloud[:, 1], s=1.5, color=shades(norm(k)), alpha=0.5, lw=0)
    fig.colorbar(ScalarMappable(norm, shades), ax=ax_path, shrink=0.8, ticks=MaxNLocator(integer=True),
                 label="decision (particles after it)")
    plots.plot_trajectories(ax_path, [trial.poses], [trial.heights], [trial.outcome], legend=False)
    cloud_handle = Line2D([], [], ls="", marker=".", color="0.4", label="particles (predicted next pose)")
    ax_path.legend(handles=plots.course_handles() + plots.trajectory_handles([trial.outcome]) + [cloud_handle],
                   loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=3, fontsize=7, frameon=False)
    title = f"particles every {every} decisions; outcome: {trial.outcome}{note}"
    ax_path.set_title(title + (f"\nhelp called at decision {helped}: {rule}" if rule else ""), fontsize="medium")

    modes = sorted({m for d in trial.decisions for m, p in d.probabilities.items() if p > 0},
                   key=lambda m: (m == gait.HELP, m))
    P = np.array([[d.probabilities.get(m, 0.0) for m in modes] for d in trial.decisions])
    edges = np.arange(len(P) + 1)  # decision k holds from k to k + 1
    held = np.vstack([P, P[-1:]])
    ax_modes.stackplot(edges, held.T, labels=[plots.mode_label(m) for m in modes],
                       colors=[plots.MODE_COLOURS[m] for m in modes], step="post", alpha=0.85)
    majority = [d.agreement for d in trial.decisions]
    ax_modes.plot(edges, majority + majority[-1:], drawstyle="steps-post", color="black", lw=1.0,
                  label="majority share")
    help_colour = plots.OUTCOME_COLOURS["help"]
    if help_threshold is not None:
        ax_modes.axhline(help_threshold, color=help_colour, ls="--", lw=1.0, label="help threshold")
    if helped is not None:
        ax_modes.axvspan(helped, helped + 1, facecolor="none", edgecolor=help_colour, hatch="xx", lw=1.5,
                         label=f"help ({trial.decisions[helped].help_reason or 'no reason'})")
        ax_modes.text(helped + 0.5, 0.5, f"help: {trial.decisions[helped].help_reason or 'no reason'}",
                      rotation=90, ha="center", va="center", fontsize=8, clip_on=True,
                      bbox={"facecolor": "white", "edgecolor": help_colour, "boxstyle": "round,pad=0.3"})
    ax_modes.set_xlim(0, len(P))
    ax_modes.set_ylim(0, 1)
    ax_modes.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax_modes.set_xlabel("decision (gait step)")
    ax_modes.set_ylabel("p(next mode | measurements)")
    ax_modes.legend(loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=2, fontsize=7, frameon=False)
    ax_modes.set_title("mode probabilities (Eq. 6)", fontsize="medium")
    return _save(fig, path)


#: the outcome columns of a stress result, stacked in this order, drawn in the colours of the trials' outcomes
STRESS_OUTCOMES = {OUTCOME_COLUMNS[outcome]: outcome for outcome in ("goal", "help", "collision", "timeout")}


def stress_outcomes(result: dict, path: str | Path) -> str:
    """Stacked bars of success, call for help, collision (a Gymnasium robot's failure by acting) and timeout per
    policy, one group per condition."""
    conditions = list(result["conditions"])
    kinds = list(result["conditions"][conditions[0]])
    width = 0.8 / len(kinds)
    fig, ax = plt.subplots(figsize=(max(6.0, 1.6 * len(conditions)), 4.2), layout="constrained")
    for j, kind in enumerate(kinds):
        x = np.arange(len(conditions)) + (j - (len(kinds) - 1) / 2) * width
        bottom = np.zeros(len(conditions))
        for outcome, drawn_as in STRESS_OUTCOMES.items():
            column = outcome if outcome in result["conditions"][conditions[0]][kind] else "failure"  # a Gymnasium row
            counts = np.array([result["conditions"][c][kind][column] for c in conditions], dtype=float)
            ax.bar(x, counts, width * 0.92, bottom=bottom, color=plots.OUTCOME_COLOURS[drawn_as], edgecolor="white",
                   linewidth=0.5, label=column if j == 0 else None)
            bottom += counts
        for xi in x:
            ax.text(xi, -0.04 * result["runs"], kind, ha="center", va="top", fontsize=7, rotation=90)
    ax.set_xticks(np.arange(len(conditions)), conditions)
    ax.tick_params(axis="x", pad=28)
    ax.set_ylabel(f"trials (of {result['runs']})")
    ax.set_ylim(0, result["runs"] * 1.05)
    ax.yaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_title(f"stress conditions on {result['course']!r}: {result['demos']} demonstrations, seed {result['seed']}")
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.22), ncol=4, frameon=False)
    return _save(fig, path)


def sweep_failure_rates(groups: Sequence[dict], path: str | Path) -> str:
    """The failure rate with its 95 % Wilson interval per condition (groups along x) and policy (one marker each),
    from a sweep's cells pooled per condition and policy (``sweep.pooled``)."""
    conditions = list(dict.fromkeys(group["condition"] for group in groups))
    kinds = list(dict.fromkeys(group["policy"] for group in groups))
    width = 0.8 / len(kinds)
    fig, ax = plt.subplots(figsize=(max(6.0, 1.2 * len(conditions)), 4.2), layout="constrained")
    for j, kind in enumerate(kinds):
        mine = {group["condition"]: group for group in groups if group["policy"] == kind}
        x = np.array([i for i, c in enumerate(conditions) if c in mine]) + (j - (len(kinds) - 1) / 2) * width
        rows = [mine[c] for c in conditions if c in mine]
        rate = np.array([row["failure"] / row["trials"] if row["trials"] else np.nan for row in rows])
        low = np.array([row["failure_ci"][0] for row in rows])
        high = np.array([row["failure_ci"][1] for row in rows])
        ax.errorbar(x, 100 * rate, yerr=100 * np.vstack([rate - low, high - rate]), fmt="o", capsize=3,
                    label=f"{POLICY_TITLES.get(kind, kind)}")
    ax.set_xticks(np.arange(len(conditions)), conditions, rotation=20)
    ax.set_ylabel("failure rate, % (95 % Wilson interval)")
    ax.set_ylim(bottom=0)
    trials = sum(group["trials"] for group in groups)
    ax.set_title(f"failures per condition and policy ({trials} trials)")
    ax.legend(loc="upper left", frameon=False)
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
    for ax in (top, bottom):  # counts
        ax.yaxis.set_major_locator(MaxNLocator(integer=True))
    top.set_ylabel(f"autonomous successes (of {trials})")
    bottom.set_ylabel("operator steps in the trials")
    bottom.set_xlabel("round")
    bottom.set_xticks([row["round"] for row in rounds])
    top.set_title(f"learning from help calls on {course!r}")
    top.legend(frameon=False)
    return _save(fig, path)

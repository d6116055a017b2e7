"""Course and trajectory drawing (matplotlib), shared by the commands that make figures.

    import matplotlib; matplotlib.use("Agg"); import matplotlib.pyplot as plt
    from services import plots
    fig, ax = plt.subplots()
    plots.plot_course(ax, course)
    plots.plot_trajectories(ax, [r.true_poses for r in runs], [r.heights for r in runs])

Walls are drawn at their real thickness, overhead obstacles hatched (only the high gait collides),
low obstacles solid, the start region dashed and the goal green. Trajectories are coloured per step
by the gait height of that step and end in their outcome's marker. One colour means one thing in every
figure: blue the high gait (and the high-gait modes, in shades of blue), orange the low gait (its modes in
shades of orange), and each outcome its colour (``OUTCOME_COLOURS``). ``legend=False`` leaves the legend to
the caller (``course_handles``, ``trajectory_handles``), e.g. one legend for a grid of panels.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
from matplotlib.axes import Axes
from matplotlib.collections import LineCollection
from matplotlib.lines import Line2D
from matplotlib.patches import Patch, Polygon, Rectangle

from shared import gait
from shared.course import Course

HEIGHT_COLOURS = {"high": "tab:blue", "low": "tab:orange"}
#: the outcomes of a run (shared.messages.OUTCOMES), each with its own colour and marker in every figure
OUTCOME_COLOURS = {"goal": "#2e7d32", "collision": "#c62828", "help": "#00acc1", "timeout": "#757575"}
OUTCOME_MARKERS = {"goal": "*", "collision": "X", "help": "^", "timeout": "s"}
#: every mode in its gait height's colour family (shades of blue: high; of orange: low); HELP in the help colour
MODE_COLOURS = {gait.HS: "tab:blue", gait.HR: "#6baed6", gait.HF: "#08306b",
                gait.LS: "tab:orange", gait.LR: "#fdae6b", gait.LF: "#8c2d04", gait.HELP: OUTCOME_COLOURS["help"]}
_TURNS = {0: "straight", 1: "turn left", -1: "turn right"}
_WALL_COLOUR = "0.25"
_LOW_COLOUR = "saddlebrown"
_OVERHEAD_COLOUR = "tab:purple"
_GOAL_COLOUR = "tab:green"


def mode_label(code: int) -> str:
    """A mode code named for a reader: ``HR: high gait, turn right``, ``HELP: stop, call for help``."""
    name = gait.mode_name(code)
    if code == gait.HELP:
        return f"{name}: stop, call for help"
    return f"{name}: {gait.height_of(code)} gait, {_TURNS[gait.turn_of(code)]}"


def course_handles() -> list:
    """Legend entries of the parts ``plot_course`` draws."""
    return [
        Patch(color=_WALL_COLOUR, label="wall"),
        Patch(facecolor=_OVERHEAD_COLOUR, alpha=0.3, hatch="///", edgecolor=_OVERHEAD_COLOUR,
              label="overhead (high gait collides)"),
        Patch(facecolor=_LOW_COLOUR, alpha=0.8, label="low obstacle"),
        Patch(facecolor="none", edgecolor="black", ls="--", label="start region"),
        Patch(facecolor=_GOAL_COLOUR, alpha=0.3, label="goal"),
    ]


def trajectory_handles(outcomes: Sequence[str] | None = None) -> list:
    """Legend entries of ``plot_trajectories``: the two gait heights and the marker of each outcome in
    ``outcomes`` (in the order of ``OUTCOME_MARKERS``)."""
    handles = [Line2D([], [], color=colour, lw=1.5, label=f"{height} gait") for height, colour in HEIGHT_COLOURS.items()]
    present = set(outcomes or ())
    handles += [_outcome_marker(outcome, label=f"end: {outcome}") for outcome in OUTCOME_MARKERS if outcome in present]
    return handles


def _outcome_marker(outcome: str, x=(), y=(), **kwargs) -> Line2D:
    return Line2D(x, y, ls="", marker=OUTCOME_MARKERS[outcome], color=OUTCOME_COLOURS[outcome],
                  markeredgecolor="black", markeredgewidth=0.6, ms=9 if outcome == "goal" else 7, **kwargs)


def plot_course(ax: Axes, course: Course, show_route: bool = False, legend: bool = True) -> None:
    """Draw the course on ``ax`` (equal aspect), with a legend of its parts unless ``legend`` is False."""
    for wall in course.walls:
        for a, b in wall.segments:
            ax.add_patch(Polygon(_thick_segment(a, b, wall.thickness), closed=True, color=_WALL_COLOUR, lw=0))
    for polygon in course.overhead:
        ax.add_patch(
            Polygon(polygon, closed=True, facecolor=_OVERHEAD_COLOUR, alpha=0.15, edgecolor=_OVERHEAD_COLOUR,
                    hatch="///", lw=1.0)
        )
    for polygon in course.low:
        ax.add_patch(Polygon(polygon, closed=True, facecolor=_LOW_COLOUR, alpha=0.8, edgecolor="black", lw=0.8))
    ax.add_patch(Polygon(course.goal, closed=True, facecolor=_GOAL_COLOUR, alpha=0.3, edgecolor=_GOAL_COLOUR, lw=1.5))
    start = course.start
    ax.add_patch(
        Rectangle((start.x[0], start.y[0]), start.x[1] - start.x[0], start.y[1] - start.y[0], fill=False,
                  edgecolor="black", ls="--", lw=1.0)
    )
    centre = start.centre
    for heading in (*start.heading, centre[2]):
        ax.annotate("", xy=(centre[0] + 0.2 * np.cos(heading), centre[1] + 0.2 * np.sin(heading)), xytext=centre[:2],
                    arrowprops={"arrowstyle": "->", "color": "black", "lw": 0.8})
    if show_route:
        route = course.route_points
        ax.plot(route[:, 0], route[:, 1], ":", color="0.5", lw=1.0, marker=".", label="route")
    xmin, ymin, xmax, ymax = course.bounds
    pad = 0.1
    ax.set_xlim(xmin - pad, xmax + pad)
    ax.set_ylim(ymin - pad, ymax + pad)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    if legend:
        _add_legend(ax, course_handles())


def plot_trajectories(
    ax: Axes,
    trajectories: Sequence[np.ndarray],
    heights: Sequence[Sequence[str]],
    outcomes: Sequence[str] | None = None,
    legend: bool = True,
) -> None:
    """Draw (n+1, 3) pose sequences; segment k (pose k -> k+1) takes the colour of ``heights[k + 1]``,
    the height that step was walked in. With ``outcomes``, each run ends in its outcome's marker."""
    if len(trajectories) != len(heights):
        raise ValueError(f"need one height sequence per trajectory, got {len(trajectories)} and {len(heights)}")
    for index, (poses, run_heights) in enumerate(zip(trajectories, heights)):
        poses = np.asarray(poses, dtype=float)
        if poses.ndim != 2 or poses.shape[1] < 2 or len(run_heights) != len(poses):
            raise ValueError(f"trajectory {index}: expected (n+1, 3) poses and n+1 heights, "
                             f"got {poses.shape} and {len(run_heights)}")
        segments = np.stack([poses[:-1, :2], poses[1:, :2]], axis=1)
        colours = [HEIGHT_COLOURS[h] for h in run_heights[1:]]
        ax.add_collection(LineCollection(segments, colors=colours, linewidths=1.2, alpha=0.8))
        ax.plot(*poses[0, :2], "o", color="black", ms=2.5)
        if outcomes is not None:
            ax.add_line(_outcome_marker(outcomes[index], poses[-1:, 0], poses[-1:, 1], zorder=3))
    if legend:
        _add_legend(ax, trajectory_handles(outcomes))


def _thick_segment(a: np.ndarray, b: np.ndarray, thickness: float) -> np.ndarray:
    """Rectangle (with square caps) covering a segment of the given thickness."""
    direction = (b - a) / np.linalg.norm(b - a)
    normal = np.array([-direction[1], direction[0]]) * 0.5 * thickness
    a, b = a - direction * 0.5 * thickness, b + direction * 0.5 * thickness
    return np.array([a + normal, b + normal, b - normal, a - normal])


def _add_legend(ax: Axes, handles: list) -> None:
    """Merge ``handles`` into the legend already on ``ax`` so course and trajectories share one box."""
    existing = ax.get_legend()
    previous = list(existing.legend_handles) if existing is not None else []
    seen = {h.get_label() for h in previous}
    ax.legend(handles=previous + [h for h in handles if h.get_label() not in seen], loc="best", fontsize=7,
              framealpha=0.9)

"""Course and trajectory drawing (matplotlib), shared by the commands that make figures.

    import matplotlib; matplotlib.use("Agg"); import matplotlib.pyplot as plt
    from services import plots
    fig, ax = plt.subplots()
    plots.plot_course(ax, course)
    plots.plot_trajectories(ax, [r.true_poses for r in runs], [r.heights for r in runs])

Walls are drawn at their real thickness, overhead obstacles hatched (only the high gait collides),
low obstacles solid, the start region dashed and the goal green. Trajectories are coloured per step
by the gait height of that step.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
from matplotlib.axes import Axes
from matplotlib.collections import LineCollection
from matplotlib.lines import Line2D
from matplotlib.patches import Patch, Polygon, Rectangle

from shared.course import Course

HEIGHT_COLOURS = {"high": "tab:blue", "low": "tab:orange"}
_WALL_COLOUR = "0.25"
_LOW_COLOUR = "saddlebrown"
_OVERHEAD_COLOUR = "tab:purple"
_GOAL_COLOUR = "tab:green"


def plot_course(ax: Axes, course: Course, show_route: bool = False) -> None:
    """Draw the course on ``ax`` (equal aspect) with a legend of its parts."""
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
    _add_legend(ax, [
        Patch(color=_WALL_COLOUR, label="wall"),
        Patch(facecolor=_OVERHEAD_COLOUR, alpha=0.3, hatch="///", edgecolor=_OVERHEAD_COLOUR,
              label="overhead (high gait collides)"),
        Patch(facecolor=_LOW_COLOUR, alpha=0.8, label="low obstacle"),
        Patch(facecolor="none", edgecolor="black", ls="--", label="start region"),
        Patch(facecolor=_GOAL_COLOUR, alpha=0.3, label="goal"),
    ])


def plot_trajectories(
    ax: Axes,
    trajectories: Sequence[np.ndarray],
    heights: Sequence[Sequence[str]],
    outcomes: Sequence[str] | None = None,
) -> None:
    """Draw (n+1, 3) pose sequences; segment k (pose k -> k+1) takes the colour of ``heights[k + 1]``,
    the height that step was walked in. Runs that did not reach the goal end in a red cross."""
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
        if outcomes is not None and outcomes[index] != "goal":
            ax.plot(*poses[-1, :2], "x", color="red", ms=7, mew=2)
    handles = [Line2D([], [], color=colour, lw=1.5, label=f"{height} gait") for height, colour in HEIGHT_COLOURS.items()]
    if outcomes is not None and any(outcome != "goal" for outcome in outcomes):
        handles.append(Line2D([], [], color="red", marker="x", ls="", mew=2, label="run failed"))
    _add_legend(ax, handles)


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

"""The experiment's figures say what they mean: decisions drawn as steps, gait codes named, one colour per meaning,
legends off the data, a colour bar for the particles, the help rule marked, one marker per outcome, integer counts.
Each figure is built from small hand-made trials and checked on its matplotlib objects."""

from __future__ import annotations

import colorsys

import matplotlib
import numpy as np
import pytest
from matplotlib.colors import to_rgb

from services import plots
from services.courses import load_course
from services.experiment import figures
from services.experiment.offline import Trial
from shared.messages import OUTCOMES
from shared.policy import PolicyDecision
from shared import gait

matplotlib.use("Agg")


@pytest.fixture
def drawn(monkeypatch):
    """The figures the functions under test saved, still open."""
    figs = []

    def keep(fig, path):
        figs.append(fig)
        fig.canvas.draw()
        return str(path)

    monkeypatch.setattr(figures, "_save", keep)
    yield figs
    for fig in figs:
        matplotlib.pyplot.close(fig)


@pytest.fixture(scope="module")
def course():
    return load_course("default")


def _trial(outcome: str, modes: list[int], policy: str = "bayes", reason: str = "majority") -> Trial:
    """A run of len(modes) decisions along y = 0.5 from the start region; the last is HELP for a help outcome."""
    n = len(modes)
    poses = np.column_stack([np.linspace(0.4, 0.4 + 0.15 * n, n + 1), np.full(n + 1, 0.5), np.zeros(n + 1)])
    heights = ["high"] + [gait.height_of(m) if m != gait.HELP else "high" for m in modes]
    decisions = []
    for k, mode in enumerate(modes):
        walking = gait.HS if mode == gait.HELP else mode
        probabilities = {gait.HS: 0.6 if walking == gait.HS else 0.2, gait.LS: 0.2, gait.HR: 0.2}
        probabilities[walking] = probabilities.get(walking, 0.0) + (0.6 if walking != gait.HS else 0.0)
        total = sum(probabilities.values())
        probabilities = {m: p / total for m, p in probabilities.items()}
        decisions.append(PolicyDecision(mode, probabilities, max(probabilities.values()), tuple(poses[k]),
                                        (0.01, 0.01, 0.01), reason if mode == gait.HELP else ""))
    rng = np.random.default_rng(len(modes))
    particles = [poses[k + 1] + rng.normal(0, 0.02, (50, 3)) for k in range(n)]
    return Trial(policy=policy, start=tuple(poses[0]), outcome=outcome, distance=0.15 * n, steps=n,
                 true_poses=poses, poses=poses, heights=heights, modes=list(modes), decisions=decisions,
                 particles=particles if policy == "bayes" else [])


def _outside(legend, ax) -> bool:
    return not legend.get_window_extent().overlaps(ax.get_window_extent())


# -- Fig. 8: bayes_particles.png


def test_decisions_are_steps_not_slopes(course, drawn):
    figures.belief_along_path(course, _trial("goal", [gait.HS, gait.LS, gait.HR]), "fig8.png", help_threshold=0.25)
    ax_path, ax_modes = drawn[0].axes[:2]
    majority = next(line for line in ax_modes.get_lines() if line.get_label() == "majority share")
    assert majority.get_drawstyle() == "steps-post"
    for band in ax_modes.collections:  # every edge of every probability band is level or upright
        vertices = band.get_paths()[0].vertices
        dx, dy = np.diff(vertices[:, 0]), np.diff(vertices[:, 1])
        assert np.all((np.abs(dx) < 1e-9) | (np.abs(dy) < 1e-9)), "a probability band joins decisions by a slope"
    assert ax_modes.get_xlim() == (0, 3)  # the last decision holds for a step too
    assert all(float(t).is_integer() for t in ax_modes.get_xticks())


def test_gait_codes_are_named_and_coloured_by_height(course, drawn):
    figures.belief_along_path(course, _trial("goal", [gait.HS, gait.LS, gait.HR]), "fig8.png")
    ax_modes = drawn[0].axes[1]
    labels = [t.get_text() for t in ax_modes.get_legend().get_texts()]
    for code in (gait.HS, gait.LS, gait.HR):
        assert plots.mode_label(code) in labels
    assert plots.mode_label(gait.HR) == "HR: high gait, turn right"
    assert plots.mode_label(gait.LF) == "LF: low gait, turn left"
    bands = {band.get_label(): band for band in ax_modes.collections}
    for code in (gait.HS, gait.LS, gait.HR):
        assert np.allclose(bands[plots.mode_label(code)].get_facecolor()[0][:3], to_rgb(plots.MODE_COLOURS[code]))


def _hue(colour) -> float:
    return colorsys.rgb_to_hsv(*to_rgb(colour))[0] * 360


def test_one_colour_per_meaning():
    """Orange is the low gait in the path and in the mode panel, blue the high gait; nothing else shares them."""
    assert plots.MODE_COLOURS[gait.HS] == plots.HEIGHT_COLOURS["high"]
    assert plots.MODE_COLOURS[gait.LS] == plots.HEIGHT_COLOURS["low"]
    for code in gait.WALK_MODES:
        hue = _hue(plots.MODE_COLOURS[code])
        assert (15 <= hue <= 45) if gait.is_low(code) else (195 <= hue <= 240), (gait.mode_name(code), hue)
    outcome_hues = [_hue(c) for c in plots.OUTCOME_COLOURS.values() if colorsys.rgb_to_hsv(*to_rgb(c))[1] > 0.2]
    assert not any(15 <= h <= 45 or 195 <= h <= 240 for h in outcome_hues)
    assert plots.MODE_COLOURS[gait.HELP] == plots.OUTCOME_COLOURS["help"]


def test_legends_are_off_the_data_and_the_particles_have_a_colour_bar(course, drawn):
    figures.belief_along_path(course, _trial("goal", [gait.HS] * 7), "fig8.png", help_threshold=0.25)
    fig = drawn[0]
    ax_path, ax_modes = fig.axes[:2]
    for ax in (ax_path, ax_modes):
        assert ax.get_legend() is not None and _outside(ax.get_legend(), ax)
    bars = [ax for ax in fig.axes if getattr(ax, "_colorbar", None) is not None]
    assert len(bars) == 1 and "decision" in bars[0].get_ylabel()
    assert bars[0]._colorbar.vmin == 0 and bars[0]._colorbar.vmax == 6
    assert all(float(t).is_integer() for t in bars[0].get_yticks())  # decisions are whole


@pytest.mark.parametrize("reason", ["majority", "coverage", "clearance"])
def test_the_help_rule_that_fired_is_marked(course, drawn, reason):
    trial = _trial("help", [gait.HS, gait.HS, gait.HELP], reason=reason)
    figures.belief_along_path(course, trial, "fig8.png", help_threshold=0.25)
    ax_path, ax_modes = drawn[0].axes[:2]
    assert figures.HELP_RULES[reason] in ax_path.get_title()
    assert any(reason in t.get_text() for t in ax_modes.texts)
    span = [p for p in ax_modes.patches if p.get_label().startswith("help")]
    assert len(span) == 1 and np.allclose(span[0].get_path().get_extents().x0, 0)  # axvspan: axes coords
    assert [t.get_text() for t in ax_modes.get_legend().get_texts()].count(f"help ({reason})") == 1


# -- trajectories.png


def test_trajectories_grid_one_legend_one_marker_per_outcome(course, drawn):
    outcomes = list(OUTCOMES)
    trials = {kind: [_trial(o, [gait.HS, gait.LS, gait.HS] + ([gait.HELP] if o == "help" else []), policy=kind)
                     for o in outcomes] for kind in ("bayes", "knn", "gmm", "bc")}
    figures.trajectories(course, trials, "trajectories.png")
    fig = drawn[0]
    width, height = fig.get_size_inches()
    assert 0.75 <= width / height <= 2.0, (width, height)
    assert len(fig.axes) == 4 and len({round(ax.get_position().y0, 3) for ax in fig.axes}) == 2  # a 2 x 2 grid
    assert all(ax.get_legend() is None for ax in fig.axes) and len(fig.legends) == 1
    legend = fig.legends[0]
    assert all(_outside(legend, ax) for ax in fig.axes)
    markers = {}
    for handle, text in zip(legend.legend_handles, legend.get_texts()):
        if text.get_text().startswith("end: "):
            markers[text.get_text()[5:]] = (handle.get_marker(), handle.get_color())
    assert set(markers) == set(OUTCOMES)
    assert len({m for m, _ in markers.values()}) == 4 and len({c for _, c in markers.values()}) == 4
    for ax in fig.axes:  # each trial's end carries its outcome's marker
        drawn_markers = [line.get_marker() for line in ax.get_lines() if line.get_marker() not in ("None", "o")]
        assert sorted(drawn_markers) == sorted(plots.OUTCOME_MARKERS[o] for o in outcomes)


def test_a_single_policy_is_one_panel(course, drawn):
    figures.trajectories(course, {"knn": [_trial("goal", [gait.HS], policy="knn")]}, "trajectories.png")
    assert len(drawn[0].axes) == 1 and len(drawn[0].legends) == 1


# -- stress.png and learning_curve.png


def test_stress_counts_are_integers(drawn):
    row = {"success": 2, "help": 1, "collision": 0, "timeout": 0}
    result = {"course": "default", "demos": 4, "seed": 0, "runs": 3,
              "conditions": {"nominal": {"bayes": row, "knn": row}, "dropout20": {"bayes": row, "knn": row}}}
    figures.stress_outcomes(result, "stress.png")
    ax = drawn[0].axes[0]
    ticks = [t for t in ax.get_yticks() if 0 <= t <= 3]
    assert len(ticks) >= 2 and all(float(t).is_integer() for t in ticks), ticks
    assert np.allclose(ax.patches[0].get_facecolor()[:3], to_rgb(plots.OUTCOME_COLOURS["goal"]))  # success


def test_learning_curve_counts_are_integers(drawn):
    rounds = [{"round": r, "trials": 3, "autonomous_success": s, "operator_steps": o}
              for r, s, o in ((0, 1, 3), (1, 2, 2), (2, 3, 1))]
    figures.learning_curve("default", rounds, None, "learning_curve.png")
    for ax in drawn[0].axes:
        assert all(float(t).is_integer() for t in ax.get_yticks())


# -- the pipe robot's Figs. 2-4


class _PipeModel:
    """Just what the pipe figures read of a fitted model: two modes, their densities and switching."""

    modes_ = np.array([1, 2])

    class state:
        modes_ = np.array([1, 2])

        @staticmethod
        def density(grid, x, m):
            return np.exp(-0.5 * ((grid[:, 0] - x[:, 0] - 0.1 * m) / 0.01) ** 2)

    class mode:
        @staticmethod
        def proba(grid, m):
            p = (grid[:, 0] > 3.0).astype(float)
            return np.column_stack([1 - p, p])


@pytest.mark.parametrize("which", ["state", "mode", "imitation"])
def test_pipe_legends_are_off_the_data(monkeypatch, which):
    from services import pipe_figures

    figs = []
    monkeypatch.setattr(pipe_figures, "_save", lambda fig, path: figs.append(fig) or fig.canvas.draw())
    if which == "state":
        pipe_figures.state_model_figure(_PipeModel, "fig2.png")
    elif which == "mode":
        pipe_figures.mode_model_figure(_PipeModel, 6.0, "fig3.png")
    else:
        steps = 20
        probabilities = np.column_stack([np.linspace(0, 1, steps), np.linspace(1, 0, steps)])
        pipe_figures.imitation_figure(np.linspace(0, 6, steps), probabilities, [1, 2], [1] * 10 + [2] * 10, "fig4.png")
    fig = figs[0]
    try:
        legends = list(fig.legends) + [ax.get_legend() for ax in fig.axes if ax.get_legend() is not None]
        assert len(legends) == 1
        assert all(_outside(legends[0], ax) for ax in fig.axes)
    finally:
        matplotlib.pyplot.close(fig)

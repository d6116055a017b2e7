"""Figures 2–4 of paper §4 for the 1-D pipe robot (matplotlib, Agg backend, PNG files).

    from services import pipe_figures
    pipe_figures.state_model_figure(model, "fig2.png")       # p(x_{t+1} | x_t, m) at a few x_t
    pipe_figures.mode_model_figure(model, x_max, "fig3.png")  # p(m_{t+1} | x_t, m_t) over x
    pipe_figures.imitation_figure(steps, probabilities, modes, demonstrator_modes, "fig4.png")
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

_MODE_NAMES = {1: "mode 1 (fast)", 2: "mode 2 (slow)"}


def _name(m: int) -> str:
    return _MODE_NAMES.get(int(m), f"mode {int(m)}")


def state_model_figure(model, path, positions=(0.5, 2.0, 4.0, 6.0), reach: float = 0.5) -> Path:
    """Fig. 2: the learned next-state density of each mode at a few current positions."""
    fig, axes = plt.subplots(1, len(positions), figsize=(3.2 * len(positions), 3.3), sharey=False, layout="constrained")
    for ax, x in zip(np.atleast_1d(axes), positions):
        grid = np.linspace(x - 0.1, x + reach, 600)[:, None]
        for m in model.state.modes_:
            density = model.state.density(grid, np.full_like(grid, x), int(m))
            ax.plot(grid[:, 0], density, label=_name(m))
        ax.axvline(x, color="grey", lw=0.8, ls=":")
        ax.set_title(f"$x_t$ = {x:g}")
        ax.set_xlabel("$x_{t+1}$")
    np.atleast_1d(axes)[0].set_ylabel("$p(x_{t+1} | x_t, m)$")
    _legend_below(fig, np.atleast_1d(axes)[0])
    fig.suptitle("Fig. 2 — state evolution model")
    return _save(fig, path)


def mode_model_figure(model, x_max: float, path) -> Path:
    """Fig. 3: the learned next-mode probabilities over the position, one panel per current mode."""
    grid = np.linspace(0.0, x_max, 800)[:, None]
    fig, axes = plt.subplots(len(model.modes_), 1, figsize=(7.0, 2.4 * len(model.modes_) + 0.4), sharex=True,
                             layout="constrained")
    for ax, m in zip(np.atleast_1d(axes), model.modes_):
        proba = model.mode.proba(grid, int(m))
        for k, m_next in enumerate(model.modes_):
            ax.plot(grid[:, 0], proba[:, k], label=f"$m_{{t+1}}$ = {_name(m_next)}")
        ax.set_ylabel("probability")
        ax.set_title(f"$p(m_{{t+1}} | x_t, m_t)$, $m_t$ = {_name(m)}", fontsize=10)
        ax.set_ylim(-0.05, 1.05)
    _legend_below(fig, np.atleast_1d(axes)[0])
    np.atleast_1d(axes)[-1].set_xlabel("$x_t$")
    fig.suptitle("Fig. 3 — mode evolution model")
    return _save(fig, path)


def imitation_figure(positions, probabilities, modes, demonstrator_modes, path) -> Path:
    """Fig. 4: heat map of the predicted mode probabilities along the run, the demonstrator's mode on top.

    positions (n,) true positions x_t; probabilities (n, K) predicted p(M | I_t); modes (K,) labels;
    demonstrator_modes (n,) the demonstrator rule's mode at each x_t.
    """
    probabilities = np.asarray(probabilities)
    steps = np.arange(len(probabilities))
    fig, (ax, ax_x) = plt.subplots(2, 1, figsize=(8.0, 4.9), sharex=True, gridspec_kw={"height_ratios": [2, 1]},
                                   layout="constrained")
    image = ax.imshow(
        probabilities.T, aspect="auto", origin="lower", cmap="viridis", vmin=0.0, vmax=1.0,
        extent=(-0.5, len(steps) - 0.5, -0.5, len(modes) - 0.5), interpolation="nearest",
    )
    row_of = {int(m): k for k, m in enumerate(modes)}
    ax.step(steps, [row_of[int(m)] for m in demonstrator_modes], where="mid", color="red", lw=1.2,
            label="demonstrator's mode")
    ax.set_yticks(range(len(modes)), [_name(m) for m in modes])
    _legend_below(fig, ax)
    fig.colorbar(image, ax=[ax, ax_x], label="$p(M_{t+1} | I_t)$")
    ax_x.plot(steps, positions, color="black", lw=1.0)
    ax_x.set_ylabel("$x_t$")
    ax_x.set_xlabel("step t")
    ax.set_title("Fig. 4 — predicted mode along the imitation run")
    return _save(fig, path)


def _legend_below(fig, ax) -> None:
    """The legend of ``ax``'s lines under the whole figure, off every panel's data."""
    fig.legend(*ax.get_legend_handles_labels(), loc="outside lower center", ncol=4, fontsize=8, frameon=False)


def _save(fig, path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path

"""``mimic pipe``: the 1-D pipe robot of paper §4, end to end.

Generates demonstrations with the demonstrator's rule, fits the HybridModel, then imitates in closed loop: the
particle filter's chosen mode drives a simulated robot from x = 0 (``shared.pipe.run_experiment``). The settings
are a preset's (``--preset``, ``shared.pipe``), with any option given on top. Writes Figs. 2–4 to ``--out`` and
prints a summary (``--json``: one JSON object).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

#: option -> its ``FilterConfig`` setting in the set-up; an option left out (None) keeps the preset's value
_FILTER_OPTIONS = {"particles": "n_particles", "candidates": "n_candidates", "radius": "radius",
                   "propagation": "propagation", "candidate_modes": "candidate_modes"}


def _points(text: str) -> tuple[float, ...]:
    try:
        points = tuple(float(p) for p in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"points must be comma-separated numbers like 2,6, got {text!r}") from None
    if not points:
        raise argparse.ArgumentTypeError("need at least one point of interest")
    return points


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from shared.filter import CANDIDATE_MODES, PROPAGATIONS
    from shared.pipe import DEFAULT, PRESET_NAMES

    parser.add_argument("--preset", choices=PRESET_NAMES, default=DEFAULT,
                        help="the set-up (shared/pipe.py): default, or authors = the authors' MATLAB code's")
    parser.add_argument("--points", type=_points, default=(2.0, 6.0), help="points of interest (default 2,6)")
    parser.add_argument("--seed", type=int, default=0, help="seed of demonstrations, robot, sensor and filter")
    parser.add_argument("--demos", type=int, help="number of demonstrations (default: the preset's)")
    parser.add_argument("--steps", type=int, help="steps per demonstration and imitation run (default: the preset's)")
    parser.add_argument("--propagation", choices=PROPAGATIONS,
                        help="particle propagation (default: the preset's; importance = paper's Algorithm 3)")
    parser.add_argument("--candidate-modes", choices=CANDIDATE_MODES,
                        help="importance: candidate modes uniform (authors' code) or from p(m'|m) (paper's text)")
    parser.add_argument("--bandwidth", type=float, help="kernel bandwidth of the LP densities (default: the preset's)")
    parser.add_argument("--particles", type=int, help="number of particles N_p (default: the preset's)")
    parser.add_argument("--candidates", type=int, help="candidates per particle N_q for importance (default: the preset's)")
    parser.add_argument("--radius", type=float,
                        help="ball radius η for importance (default: the preset's, else every move in the model)")
    parser.add_argument("--out", type=Path, default=Path("pipe-figures"), help="directory for the figures")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of a summary")


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from services import pipe_figures
    from shared import pipe
    from shared.gait import HELP

    setup = pipe.preset_setup(args.preset).override(
        training={} if args.bandwidth is None else {"bandwidth": args.bandwidth},
        filter={key: getattr(args, option) for option, key in _FILTER_OPTIONS.items()
                if getattr(args, option) is not None},
        **{name: getattr(args, option) for option, name in (("demos", "n_demos"), ("steps", "n_steps"))
           if getattr(args, option) is not None},
    )
    experiment = pipe.run_experiment(setup, points=args.points, seed=args.seed)
    model, demos, result, pf = experiment.model, experiment.demos, experiment.run, experiment.particle_filter

    x_max = max(float(Z.max()) for Z, _ in demos) + 0.5
    figures = [
        pipe_figures.state_model_figure(model, args.out / "fig2_state_model.png"),
        pipe_figures.mode_model_figure(model, x_max, args.out / "fig3_mode_model.png"),
        pipe_figures.imitation_figure(result.positions, result.probabilities, model.modes_,
                                      result.demonstrator_modes, args.out / "fig4_imitation.png"),
    ]
    densities = model.metadata_["densities"]
    summary = {
        "mode_agreement": result.mode_agreement,
        "slowed_at": result.slowed_at(args.points),
        "points": list(args.points),
        "help_steps": int(np.sum(result.modes == HELP)),
        "steps": len(result.modes),
        "final_position": float(result.positions[-1]),
        "components": {name: meta["components"] for name, meta in densities.items()},
        "fit_seconds": experiment.fit_seconds,
        "step_ms_median": 1000.0 * float(np.median(result.step_seconds)),
        "preset": args.preset,
        "propagation": pf.config.propagation,
        "candidate_modes": pf.config.candidate_modes,
        "bandwidth": model.bandwidth,
        "particles": pf.config.n_particles,
        "seed": args.seed,
        "figures": [str(p) for p in figures],
    }
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"mode agreement {summary['mode_agreement']:.3f} over {summary['steps']} steps "
              f"({args.preset} preset, {pf.config.propagation}, h={model.bandwidth:g}, N_p={pf.config.n_particles}, seed {args.seed})")
        print(f"slowed at {summary['slowed_at']} of points {summary['points']}; help calls {summary['help_steps']}")
        print(f"model fitted in {experiment.fit_seconds:.1f} s; components {summary['components']}")
        print(f"median filter step {summary['step_ms_median']:.2f} ms; figures in {args.out}")
    return 0

"""``mimic pipe``: the 1-D pipe robot of paper §4, end to end.

Generates demonstrations with the demonstrator's rule, fits the HybridModel, then imitates in closed loop: the
particle filter's chosen mode drives a simulated robot from x = 0 and measurements come from the measurement
model of the true state. Writes Figs. 2–4 to ``--out`` and prints a summary (``--json``: one JSON object).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

DEFAULT_BANDWIDTH = 0.01


def _points(text: str) -> tuple[float, ...]:
    try:
        points = tuple(float(p) for p in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"points must be comma-separated numbers like 2,6, got {text!r}") from None
    if not points:
        raise argparse.ArgumentTypeError("need at least one point of interest")
    return points


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from shared.filter import PROPAGATIONS

    parser.add_argument("--points", type=_points, default=(2.0, 6.0), help="points of interest (default 2,6)")
    parser.add_argument("--seed", type=int, default=0, help="seed of demonstrations, robot, sensor and filter")
    parser.add_argument("--demos", type=int, default=10, help="number of demonstrations (default 10)")
    parser.add_argument("--steps", type=int, default=100, help="steps per demonstration and imitation run")
    parser.add_argument("--propagation", choices=PROPAGATIONS, default="sample",
                        help="particle propagation (default: sample; importance = paper's Algorithm 3)")
    parser.add_argument("--bandwidth", type=float, default=DEFAULT_BANDWIDTH,
                        help=f"kernel bandwidth of the LP densities (default {DEFAULT_BANDWIDTH})")
    parser.add_argument("--particles", type=int, default=200, help="number of particles N_p (default 200)")
    parser.add_argument("--candidates", type=int, default=32, help="candidates per particle N_q (importance)")
    parser.add_argument("--radius", type=float, default=None,
                        help="ball radius η for importance (default: covers every move in the model)")
    parser.add_argument("--out", type=Path, default=Path("pipe-figures"), help="directory for the figures")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of a summary")


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from services import pipe_figures
    from shared.filter import GaussianMeasurement, ParticleFilter
    from shared import training
    from shared.pipe import DemonstratorRule, PipeRobot, generate_demonstrations, imitate

    if args.demos < 1 or args.steps < 2 or args.particles < 1 or args.candidates < 1 or args.bandwidth <= 0:
        raise ValueError("need --demos >= 1, --steps >= 2, --particles >= 1, --candidates >= 1, --bandwidth > 0")
    rng = np.random.default_rng(args.seed)
    rule = DemonstratorRule(points=args.points)
    robot = PipeRobot()
    demos = generate_demonstrations(n_demos=args.demos, n_steps=args.steps, rule=rule, robot=robot, rng=rng)

    start = time.perf_counter()
    # the paper's settings (the "paper" training preset) with the chosen kernel width
    model = training.build_model(training.resolve_params({"bandwidth": args.bandwidth}, preset=training.PAPER))
    model.fit(demos)
    fit_seconds = time.perf_counter() - start

    measurement = GaussianMeasurement()
    particle_filter = ParticleFilter(
        model, measurement, n_particles=args.particles, n_candidates=args.candidates, radius=args.radius,
        propagation=args.propagation, rng=args.seed,
    )
    result = imitate(particle_filter, rule, robot, measurement, args.steps, rng)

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
        "help_steps": int(np.sum(result.modes == -1)),
        "steps": len(result.modes),
        "final_position": float(result.positions[-1]),
        "components": {name: meta["components"] for name, meta in densities.items()},
        "fit_seconds": fit_seconds,
        "step_ms_median": 1000.0 * float(np.median(result.step_seconds)),
        "propagation": args.propagation,
        "bandwidth": args.bandwidth,
        "particles": args.particles,
        "seed": args.seed,
        "figures": [str(p) for p in figures],
    }
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"mode agreement {summary['mode_agreement']:.3f} over {summary['steps']} steps "
              f"({args.propagation}, h={args.bandwidth}, N_p={args.particles}, seed {args.seed})")
        print(f"slowed at {summary['slowed_at']} of points {summary['points']}; help calls {summary['help_steps']}")
        print(f"model fitted in {fit_seconds:.1f} s; components {summary['components']}")
        print(f"median filter step {summary['step_ms_median']:.2f} ms; figures in {args.out}")
    return 0

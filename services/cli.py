"""mimic: imitation by Bayesian filtering over Zenoh services, one sub-command per job.

Each sub-command lives in its own module exposing ``add_arguments(parser)`` and ``run(args) -> int``;
modules are imported only when their sub-command runs, so ``mimic --help`` stays fast.
"""

from __future__ import annotations

import argparse
import importlib
import sys

#: sub-command name -> (module path, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "pipe": ("services.commands.pipe", "1-D pipe robot of §4: demonstrations, fit, particle-filter imitation, Figs. 2-4"),
    "sim": ("services.commands.sim", "run the scripted expert on a hexapod course; counts, distance, figure"),
    "up": ("services.commands.up", "start router + plant + logger + trainer + Foxglove bridge (+ --teleop) and "
                                   "stream their logs until Ctrl-C"),
    "record": ("services.commands.record", "record N expert demonstrations through the services as MCAP files"),
    "experiment": ("services.commands.experiment", "Table 1: demonstrate, train, imitate with bayes/knn/gmm/bc over the services"),
    "evaluate": ("services.commands.evaluate", "Table 1 of a model trained earlier, over the running services"),
    "improve": ("services.commands.improve", "learning from help calls: takeovers recorded, retrained, hot-swapped, round by round"),
    "view": ("services.commands.view", "a live web page of every robot, its trail, the filter's belief and each outcome"),
    "secrets": ("services.commands.secrets", "make the credentials, keys, token and TLS certificates of a deployment"),
    "fleet": ("services.commands.fleet", "a fleet of robots shared by policy workers: outcomes, latency, decisions/s, a worker killed"),
    "stress": ("services.commands.stress", "Table 1 under stress: occlusion, dropouts, slip, noise, wide starts, few or sloppy demos"),
    "sweep": ("services.commands.sweep", "a resumable grid of stress trials on Dask: per-trial rows, failure rates with intervals"),
}


def build_parser(argv: list[str]) -> argparse.ArgumentParser:
    """The full parser; only the sub-command named in ``argv`` (if any) has its module imported."""
    parser = argparse.ArgumentParser(prog="mimic", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    chosen = next((arg for arg in argv if arg in COMMANDS), None)
    for name, (module_path, help_text) in COMMANDS.items():
        sub_parser = sub.add_parser(name, help=help_text, description=help_text)
        if name == chosen:
            module = importlib.import_module(module_path)
            module.add_arguments(sub_parser)
            sub_parser.set_defaults(_run=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the sub-command; Ctrl-C and SIGTERM stop it (its clean-up runs) with exit code 130, and no traceback."""
    argv = sys.argv[1:] if argv is None else argv
    args = build_parser(argv).parse_args(argv)
    from services.zenoh_util import interrupt_on_signals

    interrupt_on_signals()
    try:
        return int(args._run(args) or 0)
    except KeyboardInterrupt:
        print(f"mimic {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())

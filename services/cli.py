"""The ``mimic`` command: one sub-command per job.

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
    "up": ("services.commands.up", "start router + plant + logger (+ --teleop) and stream their logs until Ctrl-C"),
    "record": ("services.commands.record", "record N expert demonstrations through the services as MCAP files"),
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="mimic", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, (module_path, help_text) in COMMANDS.items():
        sub_parser = sub.add_parser(name, help=help_text, description=help_text)
        sub_parser.set_defaults(_module=module_path)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    parser = build_parser()
    # Two passes: the first finds the sub-command, the second parses with its own arguments.
    known, _ = parser.parse_known_args(argv)
    module = importlib.import_module(known._module)
    sub_parser = parser._subparsers._group_actions[0].choices[known.command]  # type: ignore[union-attr]
    module.add_arguments(sub_parser)
    args = parser.parse_args(argv)
    return int(module.run(args) or 0)


if __name__ == "__main__":
    sys.exit(main())

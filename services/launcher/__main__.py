"""``python -m services.launcher [--teleop] ...``: the same as ``mimic up``."""

from __future__ import annotations

import argparse
import sys

from services.commands import up

if __name__ == "__main__":
    parser = argparse.ArgumentParser(prog="python -m services.launcher", description=up.__doc__.splitlines()[0])
    up.add_arguments(parser)
    sys.exit(up.run(parser.parse_args()))

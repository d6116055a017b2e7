"""``mimic secrets --out DIR [--tls] [--router-host NAME ...] [--robots hex1,hex2,hex3] [--owner UID[:GID]]
[--force]`` | ``mimic secrets --print-acl [--robots ...]``: make every secret a deployment needs
(services/security/local.py: Zenoh credentials per role, and per robot for the plant and teleop roles, the router's
dictionary and access-control policy, the model signing key pair, the trainer's token and, with ``--tls``, a CA
with the router's and every login's certificate), owner-readable only: every file 0600 and every folder 0700,
whatever was there before. ``--owner`` gives every path to that user (docker-compose.yml's containers run as uid
1000). docker-compose.yml mounts them from ``deploy/secrets``. ``--print-acl`` prints the access-control policy
rendered from the role table (deploy/acl.json5 is the one of the default robots)."""

from __future__ import annotations

import argparse
from pathlib import Path


def _robots(text: str) -> list[str]:
    from shared.keys import validate_robot

    robots = [validate_robot(name.strip()) for name in text.split(",") if name.strip()]
    if not robots:
        raise argparse.ArgumentTypeError("name at least one robot")
    return robots


def _owner(text: str) -> tuple[int, int]:
    from services.security.local import parse_owner

    try:
        return parse_owner(text)
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from services.security.roles import DEFAULT_ROBOTS

    what = parser.add_mutually_exclusive_group(required=True)
    what.add_argument("--out", type=Path, help="directory to write the secrets to (e.g. deploy/secrets)")
    what.add_argument("--print-acl", action="store_true", help="print the access-control policy and exit")
    parser.add_argument("--tls", action="store_true", help="also make a CA and TLS certificates")
    parser.add_argument("--router-host", action="append", default=None,
                        help="a name the router's certificate is valid for (repeatable; default: router, localhost, "
                             "127.0.0.1)")
    parser.add_argument("--robots", type=_robots, default=list(DEFAULT_ROBOTS),
                        help="the robots to make plant and teleop logins for, comma-separated; each may publish "
                             f"under its own robot's keys only (default: {','.join(DEFAULT_ROBOTS)})")
    parser.add_argument("--owner", type=_owner, default=None, metavar="UID[:GID]",
                        help="make every path this user's (e.g. 1000 for the docker containers; needs root)")
    parser.add_argument("--force", action="store_true", help="replace secrets already in --out")


def run(args: argparse.Namespace) -> int:
    import sys

    from services.security.local import DEFAULT_ROUTER_HOSTS, LocalSecrets, secrets_made
    from services.security.roles import render_acl

    if args.print_acl:
        sys.stdout.write(render_acl(args.robots))
        return 0
    if secrets_made(args.out) and not args.force:
        print(f"mimic secrets: {args.out} already holds secrets (--force replaces them)", file=sys.stderr)
        return 1
    hosts = tuple(args.router_host) if args.router_host else DEFAULT_ROUTER_HOSTS
    secrets = LocalSecrets.create(args.out, tls=args.tls, router_hosts=hosts, robots=args.robots)
    if args.owner is not None:
        try:
            secrets.give_to(*args.owner)
        except PermissionError as error:
            print(f"mimic secrets: cannot give {args.out} to {args.owner[0]}:{args.owner[1]} ({error}); run it as root "
                  f"(sudo), or `sudo chown -R {args.owner[0]}:{args.owner[1]} {args.out}`", file=sys.stderr)
            return 1
    print(f"mimic secrets: wrote {sorted(p.name for p in secrets.directory.iterdir())} to {secrets.directory} "
          f"(robots {', '.join(secrets.robots)}; files 0600, folders 0700)")
    return 0

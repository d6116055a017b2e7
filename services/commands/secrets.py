"""``mimic secrets --out DIR [--tls] [--router-host NAME ...]`` | ``mimic secrets --print-acl``: make every secret a
deployment needs (services/security/local.py: per-role Zenoh credentials and the router's dictionary, the model
signing key pair, the trainer's token and, with ``--tls``, a CA with the router's and every role's certificate),
owner-readable only. docker-compose.yml mounts them from ``deploy/secrets``. ``--print-acl`` prints the
access-control policy rendered from the role table (deploy/acl.json5)."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    what = parser.add_mutually_exclusive_group(required=True)
    what.add_argument("--out", type=Path, help="directory to write the secrets to (e.g. deploy/secrets)")
    what.add_argument("--print-acl", action="store_true", help="print the access-control policy and exit")
    parser.add_argument("--tls", action="store_true", help="also make a CA and TLS certificates")
    parser.add_argument("--router-host", action="append", default=None,
                        help="a name the router's certificate is valid for (repeatable; default: router, localhost, "
                             "127.0.0.1)")
    parser.add_argument("--force", action="store_true", help="replace secrets already in --out")


def run(args: argparse.Namespace) -> int:
    import sys

    from services.security.local import DEFAULT_ROUTER_HOSTS, LocalSecrets, secrets_made
    from services.security.roles import render_acl

    if args.print_acl:
        sys.stdout.write(render_acl())
        return 0
    if secrets_made(args.out) and not args.force:
        print(f"mimic secrets: {args.out} already holds secrets (--force replaces them)", file=sys.stderr)
        return 1
    hosts = tuple(args.router_host) if args.router_host else DEFAULT_ROUTER_HOSTS
    secrets = LocalSecrets.create(args.out, tls=args.tls, router_hosts=hosts)
    print(f"mimic secrets: wrote {sorted(p.name for p in secrets.directory.iterdir())} to {secrets.directory}")
    return 0

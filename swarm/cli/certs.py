"""``swarm certs DIR --robots N``: the development CA and every node's certificate and key.

The files and their checks are :mod:`swarm.transport.security`'s; docs/security.md says how
a run uses them and how to bring an organisation's CA instead.
"""

from __future__ import annotations

import argparse
import sys

from swarm.config.errors import EXIT_OK, UserError
from swarm.transport.security import CertificateError, make_certificates


def main(args: argparse.Namespace) -> int:
    if args.robots < 1:
        raise UserError(f"--robots {args.robots}: a run has at least one robot")
    try:
        made = make_certificates(
            args.dir,
            args.robots,
            days=args.days,
            extra_names=tuple(args.san),
            new_ca=args.new_ca,
            names=args.only or None,
        )
    except (CertificateError, ValueError) as exc:
        raise UserError(str(exc)) from None
    if args.quiet:
        return EXIT_OK
    print(
        f"{made.directory}: CA {made.ca.name}, {len(made.common_names)} node certificates "
        f"({made.common_names[0]} ... {made.common_names[-1]}), valid until "
        f"{made.not_after:%Y-%m-%d %H:%M}Z; keys mode 0600",
        file=sys.stderr,
    )
    if args.verbose:  # each file, as a node's --secure DIR expects it
        print(f"  {made.ca}", file=sys.stderr)
        for name in made.common_names:
            base = made.directory / name
            print(f"  {base}.pem  {base}-key.pem", file=sys.stderr)
    return EXIT_OK

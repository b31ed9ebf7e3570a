"""The app's own program, ``voxeltrack-app`` (also ``python -m app``): ``serve`` the app, or prepare the
``demo`` sessions and serve them. ``voxeltrack serve`` and ``voxeltrack demo`` hand over to it."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="voxeltrack-app", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)
    for name, helptext in (
        ("serve", "start the web app"),
        ("demo", "prepare demo sessions and start the app"),
    ):
        s = sub.add_parser(name, help=helptext)
        s.add_argument("--host", default="127.0.0.1")
        s.add_argument("--port", type=int, default=8000)
        s.add_argument("--viser-port", type=int, default=8080)
        s.add_argument("--sessions", default="sessions")
        s.add_argument(
            "--allow-host",
            action="append",
            default=[],
            metavar="NAME",
            help="also accept requests for this host name (besides localhost); repeat for more",
        )
        if name == "demo":
            s.add_argument("--synthetic-only", action="store_true", help="skip the downloaded video demo")
            s.add_argument("--no-serve", action="store_true", help="prepare the sessions and exit")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    from voxeltrack.errors import VoxelTrackError

    try:
        if args.command == "demo":
            from voxeltrack.demo import prepare_demo_sessions
            from voxeltrack.paths import cache_dir

            lines = prepare_demo_sessions(
                Path(args.sessions), synthetic_only=args.synthetic_only, cache_dir=cache_dir(os.environ)
            )
            for line in lines:
                print(line, file=sys.stderr)
            if args.no_serve:
                return 0
        from .main import serve

        serve(args.host, args.port, args.sessions, viser_port=args.viser_port, allow_hosts=tuple(args.allow_host))
    except (VoxelTrackError, FileNotFoundError) as error:
        print(f"voxeltrack-app: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    return 0

"""``voxeltrack bench app``: the app's own benchmark (``app/bench.py``), run as the program ``python -m app.bench``.

The library never imports the app (the import contract in pyproject.toml), so this bench hands its options to
the app's program and returns what that printed.
"""

from __future__ import annotations

import argparse
import subprocess
import sys


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--views", type=int, default=5)
    parser.add_argument("--people", type=int, default=10)
    parser.add_argument("--voxels", type=int, default=50_000)
    parser.add_argument("--frames", type=int, default=40)
    parser.add_argument("--switches", type=int, default=40)


def run(args: argparse.Namespace) -> str:
    options = [f"--{k}={v}" for k, v in vars(args).items()]
    done = subprocess.run([sys.executable, "-m", "app.bench", *options], stdout=subprocess.PIPE, text=True)
    if done.returncode != 0:
        raise SystemExit(f"voxeltrack bench app: python -m app.bench ended with status {done.returncode}")
    return done.stdout.rstrip("\n")

"""The benchmark tables behind ``voxeltrack bench NAME``: one module per bench, all with one interface.

A bench module defines ``add_arguments(parser)``, its own options with the defaults it runs at, and
``run(args) -> str``, its table. ``BENCHES`` names each bench's module; the command imports only the one it
runs, so ``voxeltrack bench sparse`` loads neither OpenCV nor the 2D network. Timings live here, never in
tests' assertions.
"""

from __future__ import annotations

import argparse
import importlib
from collections.abc import Sequence
from dataclasses import dataclass
from types import ModuleType


@dataclass(frozen=True)
class BenchInfo:
    module: str  # under voxeltrack.bench
    help: str
    in_all: bool = True  # `voxeltrack bench all` runs it


BENCHES: dict[str, BenchInfo] = {
    "3d": BenchInfo("estimate3d", "3D stage: held-out synthetic accuracy and time per stage, then the dev sets"),
    "real": BenchInfo("real", "the pipeline on the real demo frames of ../shared: overlays and reprojection"),
    "groups": BenchInfo("groupseq", "close groups over time on the Shelf rig: estimation and tracking, as `run` does"),
    "tracking": BenchInfo("tracking", "tracking ablation (the paper's Table 5) on synthetic sequences"),
    "sparse": BenchInfo("sparse", "sparse convolution formulations against dense Conv3d"),
    "frontend": BenchInfo("frontend", "2D front end: speed per input size, consistency, Re-ID features"),
    "results": BenchInfo("results", "the results store against one .npz per frame"),
    "synthetic": BenchInfo("synthetic", "cost of making synthetic training scenes"),
    "review": BenchInfo("review", "review queue: recall of injected errors, flags per minute"),
    "app": BenchInfo("app_page", "the app's page and 3D scene in headless Chromium (runs `python -m app.bench`)"),
    "dask": BenchInfo("distributed", "per-frame work on local Dask clusters (takes minutes)", in_all=False),
}


def bench_module(name: str) -> ModuleType:
    """The module of bench ``name`` (one of ``BENCHES``), imported now."""
    return importlib.import_module(f"{__name__}.{BENCHES[name].module}")


def parser_of(name: str) -> argparse.ArgumentParser:
    """The options of bench ``name``, as its module declares them."""
    parser = argparse.ArgumentParser(prog=f"voxeltrack bench {name}", description=BENCHES[name].help)
    bench_module(name).add_arguments(parser)
    return parser


def run_bench(name: str, argv: Sequence[str] = ()) -> str:
    """The table of bench ``name`` run with the options ``argv`` (its own, never the outer command line);
    ``"all"``: every bench with ``in_all`` at its defaults, one table after another."""
    if name == "all":
        if argv:
            raise SystemExit(f"voxeltrack bench all takes no options (got {' '.join(argv)}); run one bench for them")
        return "\n\n".join(run_bench(n) for n, info in BENCHES.items() if info.in_all)
    if name not in BENCHES:
        raise SystemExit(f"voxeltrack bench: no bench {name!r}; choose from {', '.join([*BENCHES, 'all'])}")
    args = parser_of(name).parse_args(list(argv))
    return bench_module(name).run(args)

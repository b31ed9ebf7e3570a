"""Timings of synthetic training data: heatmap rendering, pose sampling, whole scenes
(``voxeltrack bench synthetic``).

Prints wall and CPU time per call; on a shared machine the CPU time is the steadier number. Runs on one torch
thread, as a data-loading worker would.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import numpy as np
import torch

from ..heatmaps import render_points
from ..training.synthetic import Corruption, RigArrays, floor_space, make_scene, random_rig, sample_poses


def _time(fn: Callable[[], object], *, reps: int) -> tuple[float, float]:
    """Median wall and CPU milliseconds of ``fn`` over ``reps`` calls, after one warm-up call."""
    fn()
    wall, cpu = [], []
    for _ in range(reps):
        w0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - w0)
        cpu.append(time.process_time() - c0)
    return 1e3 * statistics.median(wall), 1e3 * statistics.median(cpu)


def timing_table(*, reps: int = 30, seed: int = 0) -> str:
    torch.set_num_threads(1)
    rng = np.random.default_rng(seed)
    rows: list[tuple[str, float, float]] = []

    V, P, NJ, size = 5, 10, 15, (258, 194)
    pixels_h = torch.rand(V, P, NJ, 2) * torch.tensor(size, dtype=torch.float32)
    scores = torch.rand(V, P, NJ)
    sigma = torch.rand(V) * 1.5 + 1.5
    sigmas: tuple[tuple[str, float | torch.Tensor], ...] = (("sigma 2", 2.0), ("sigma 1.5-3 per view", sigma))
    for name, s in sigmas:

        def render(s: float | torch.Tensor = s) -> object:
            return render_points(pixels_h, scores, heatmap_size=size, sigma=s)

        t = _time(render, reps=reps)
        rows.append((f"render_points 5 views x 15 joints x 10 people, 258x194, {name}", *t))

    t = _time(lambda: sample_poses(rng, 1000), reps=max(3, reps // 5))
    rows.append(("sample_poses, 1000 poses", *t))
    t = _time(lambda: sample_poses(rng, 4), reps=reps)
    rows.append(("sample_poses, 4 poses", *t))

    # Five 1032x776 cameras (-> 258x194 heatmaps), the size the target is set for.
    rig = [c.scaled((1032, 776)) for c in random_rig(rng, num_cameras=5)]
    arrays = RigArrays.of(rig)
    space = floor_space()
    pool = sample_poses(rng, 4 * (reps + 1))
    for name, corruption in (("clean", Corruption.clean()), ("default corruption", Corruption.default())):
        it = iter(range(0, len(pool), 4))

        def scene(corruption=corruption, it=it) -> object:
            i = next(it)
            return make_scene(rng, rig, space, num_people=4, corruption=corruption, poses=pool[i : i + 4], rig=arrays)

        rows.append((f"make_scene 5 views, 4 people, 258x194, {name}, pooled poses", *_time(scene, reps=reps)))
    t = _time(lambda: make_scene(rng, rig, space, num_people=4, corruption=Corruption.default()), reps=reps)
    rows.append(("make_scene 5 views, 4 people, 258x194, default corruption, own poses", *t))

    width = max(len(r[0]) for r in rows)
    lines = [f"{'work':<{width}}  {'wall ms':>8}  {'cpu ms':>8}"]
    lines += [f"{name:<{width}}  {wall:8.2f}  {cpu:8.2f}" for name, wall, cpu in rows]
    return "\n".join(lines)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--reps", type=int, default=30)
    parser.add_argument("--seed", type=int, default=0)


def run(args: argparse.Namespace) -> str:
    return timing_table(reps=args.reps, seed=args.seed)

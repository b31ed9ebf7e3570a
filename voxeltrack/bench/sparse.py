"""Microbenchmark of the submanifold convolution against dense Conv3d (``voxeltrack bench sparse``)."""

from __future__ import annotations

import argparse
import copy
import math
import statistics
import time
from collections.abc import Callable

import torch
import torch.nn as nn

from ..sparse import SparseVolume, SubMConv3d, neighbour_table, submanifold_conv3d


def clustered_coords(shape: tuple[int, int, int], occupancy: float, *, people: int = 10, seed: int = 0) -> torch.Tensor:
    """Active voxels (N, 3) int64 of a volume like a real one: blobs around ``people`` standing bodies.

    Each body is a chain of joint blobs from the floor to head height (z up, the volume's last axis); the
    ``occupancy`` fraction of voxels nearest any blob is active: an exact count, in clusters.
    """
    g = torch.Generator().manual_seed(seed)
    X, Y, Z = shape
    axes = [torch.arange(n, dtype=torch.float32) for n in shape]
    score = torch.full(shape, -math.inf)
    for _ in range(people):
        cx = float(torch.rand((), generator=g)) * (X - 20) + 10
        cy = float(torch.rand((), generator=g)) * (Y - 20) + 10
        for h in torch.linspace(0.05, 0.85, 8).tolist():
            jx = cx + float(torch.randn((), generator=g)) * 2
            jy = cy + float(torch.randn((), generator=g)) * 2
            jz = h * Z
            # anisotropic blob: joint heatmaps back-projected from a few views smear along the rays
            sx, sy, sz = 4.0, 4.0, 3.0
            d = (
                ((axes[0] - jx) / sx)[:, None, None] ** 2
                + ((axes[1] - jy) / sy)[None, :, None] ** 2
                + ((axes[2] - jz) / sz)[None, None, :] ** 2
            )
            noise = torch.rand(shape, generator=g) * 0.3
            score = torch.maximum(score, -(d + noise))
    n_active = int(round(occupancy * X * Y * Z))
    flat = torch.topk(score.reshape(-1), n_active).indices.sort().values
    return torch.stack([flat // (Y * Z), (flat // Z) % Y, flat % Z], dim=1)


def _median_ms(fn: Callable[[], object], reps: int) -> tuple[float, float]:
    """(min, median) ms over ``reps`` calls after one warm-up call. On a shared machine the minimum is the
    figure to compare: other processes only ever add time."""
    fn()  # warm-up: first-call allocations and kernel selection
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times) * 1e3, statistics.median(times) * 1e3


def _conv_unblocked(features, table, weight, bias):
    """(a) without blocking: gather all (N, K * Cin) at once, one matmul; plain autograd."""
    N, Cin = features.shape
    Cout, _, k = weight.shape[:3]
    padded = torch.cat([features, features.new_zeros((1, Cin))])
    w = weight.permute(2, 3, 4, 1, 0).reshape(k**3 * Cin, Cout)
    return torch.addmm(bias, padded[table].reshape(N, -1), w)


def _rulebook(table: torch.Tensor) -> list[tuple[int, torch.Tensor, torch.Tensor]]:
    """(b)'s pairs: per non-centre tap, the sites that have that neighbour and the neighbour's row."""
    N, K = table.shape
    pairs = []
    for o in range(K):
        if o == K // 2:
            continue
        out_rows = (table[:, o] < N).nonzero().squeeze(1)
        pairs.append((o, out_rows, table[out_rows, o]))
    return pairs


def _conv_pairs(features, rulebook, weight, bias):
    """(b) per tap: gather the valid pairs only, matmul (Cin, Cout), index_add; plain autograd."""
    Cout, Cin, k = weight.shape[:3]
    w = weight.permute(2, 3, 4, 1, 0).reshape(k**3, Cin, Cout)
    out = torch.addmm(bias, features, w[k**3 // 2])
    for o, out_rows, in_rows in rulebook:
        out = out.index_add(0, out_rows, features[in_rows] @ w[o])
    return out


def _row(occ: float, n: int, ch: str, what: str, ms: tuple[float, float]) -> str:
    return f"{occ:>9.0%} {n:>6} {ch:>8}  {what:<47} {ms[0]:>8.1f} {ms[1]:>8.1f}"


def _bench_tables(out: list[str], occ: float, coords: torch.Tensor, shape: tuple[int, int, int], reps: int) -> None:
    N = len(coords)
    with torch.inference_mode():
        for method in ("grid", "sorted"):

            def build(m=method):
                return neighbour_table(coords, shape, 3, method=m)

            out.append(_row(occ, N, "", f"neighbour_table method={method}", _median_ms(build, reps)))
        table = neighbour_table(coords, shape, 3)
        out.append(_row(occ, N, "", "(b) rulebook from the table", _median_ms(lambda: _rulebook(table), reps)))
    valid = float((table < N).float().mean())
    out.append(f"{'':>9} {'':>6} {'':>8}  active neighbours per site: {valid * 27:.1f} of 27")


def _bench_layer(out: list[str], occ: float, vol: SparseVolume, table: torch.Tensor, cout: int, reps: int) -> None:
    N, cin = vol.features.shape
    ch = f"{cin}>{cout}"
    rulebook = _rulebook(table)
    conv = nn.Conv3d(cin, cout, 3, padding=1)
    layer = SubMConv3d.from_dense_conv(conv)
    x, w, b = vol.features, layer.weight, layer.bias
    with torch.inference_mode():
        variants = {
            "sparse (a) blocked [submanifold_conv3d]": lambda: submanifold_conv3d(x, table, w, b),
            "sparse (a) unblocked": lambda: _conv_unblocked(x, table, w, b),
            "sparse (b) per-tap pairs + index_add": lambda: _conv_pairs(x, rulebook, w, b),
        }
        for what, fn in variants.items():
            out.append(_row(occ, N, ch, f"fwd {what}", _median_ms(fn, reps)))
        dense = vol.to_dense()[None]
        out.append(_row(occ, N, ch, "fwd dense Conv3d", _median_ms(lambda: conv(dense), max(1, reps // 2))))
        conv_cl = copy.deepcopy(conv).to(memory_format=torch.channels_last_3d)  # type: ignore[call-overload]
        dense_cl = dense.contiguous(memory_format=torch.channels_last_3d)
        ms = _median_ms(lambda: conv_cl(dense_cl), max(1, reps // 2))
        out.append(_row(occ, N, ch, "fwd dense Conv3d channels_last_3d", ms))
    grad = torch.randn((N, cout))
    xg = x.clone().requires_grad_()
    variants = {
        "sparse (a) blocked [submanifold_conv3d]": lambda: submanifold_conv3d(xg, table, w, b),
        "sparse (a) unblocked": lambda: _conv_unblocked(xg, table, w, b),
        "sparse (b) per-tap pairs + index_add": lambda: _conv_pairs(xg, rulebook, w, b),
    }
    for what, fn in variants.items():

        def step(fn=fn):
            fn().backward(grad)

        out.append(_row(occ, N, ch, f"fwd+bwd {what}", _median_ms(step, reps)))
    dense_g = vol.to_dense()[None].requires_grad_()
    conv = nn.Conv3d(cin, cout, 3, padding=1)
    out.append(_row(occ, N, ch, "fwd+bwd dense Conv3d", _median_ms(lambda: conv(dense_g).sum().backward(), 1)))


def sparse_table(*, threads: int = 2, reps: int = 5) -> str:
    """Table-build and layer times: sparse formulations against dense Conv3d, 160x160x64, k = 3."""
    torch.set_num_threads(threads)
    shape = (160, 160, 64)
    out = [
        f"torch {torch.__version__}, {torch.get_num_threads()} threads, volume {shape}, k=3, {reps} reps",
        f"{'occupancy':>9} {'N':>6} {'Cin>Cout':>8}  {'what':<47} {'min ms':>8} {'med ms':>8}",
    ]
    for occ in (0.02, 0.05):
        coords = clustered_coords(shape, occ)
        _bench_tables(out, occ, coords, shape, reps)
        table = neighbour_table(coords, shape, 3)
        for cin, cout in ((15, 32), (32, 32)):
            features = torch.rand((len(coords), cin)) * 0.85 + 0.15  # like thresholded heatmap means
            _bench_layer(out, occ, SparseVolume(coords=coords, features=features, shape=shape), table, cout, reps)
    return "\n".join(out)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--reps", type=int, default=5)


def run(args: argparse.Namespace) -> str:
    return sparse_table(threads=args.threads, reps=args.reps)

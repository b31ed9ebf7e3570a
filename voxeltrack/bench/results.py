"""Benchmark of the results store: bytes per frame, write and one-frame read times, against one .npz per
frame holding the same arrays (``voxeltrack bench results``)."""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from ..camera import look_at
from ..io.results import FrameRecord, ResultsWriter, RunMeta, _encode, open_results
from ..poses import Poses3D
from ..volume import Space


def _meta(views: int) -> RunMeta:
    cams = tuple(
        look_at(
            f"{v}",
            np.array([4000 * np.cos(v), 4000 * np.sin(v), 2500.0]),
            np.array([0.0, 0.0, 1000.0]),
            focal=600,
            image_size=(1032, 776),
        )
        for v in range(views)
    )
    return RunMeta("bench", cams, Space.with_voxel_size([0, 0, 1000], [8000, 8000, 2000], 50.0))


def _record(frame: int, *, voxels: int, people: int, views: int) -> FrameRecord:
    rng = np.random.default_rng(frame)
    return FrameRecord(
        frame=frame,
        poses=Poses3D(joints=rng.normal(0, 500, (people, 15, 3)), scores=rng.uniform(0, 1, people)),
        track_ids=np.arange(people),
        root_peaks=rng.normal(0, 1000, (2 * people, 3)),
        root_scores=rng.uniform(0, 1, 2 * people),
        voxel_index=rng.integers(0, [160, 160, 40], (voxels, 3)),
        voxel_value=rng.uniform(0.15, 1, voxels),
        voxel_joint=rng.integers(0, 15, voxels),
        occlusion_weights=rng.uniform(0, 1, (people, views)),
        occlusion_boxes=rng.uniform(0, 700, (people, views, 4)),
        occlusion_depth=rng.uniform(1000, 6000, (people, views)),
        linking={"matches": [[i, i] for i in range(people)], "new": [], "ended": []},
    )


def _npz_arrays(r: FrameRecord) -> dict[str, np.ndarray]:
    return {
        "joints": r.poses.joints.astype(np.float32),
        "scores": r.poses.scores.astype(np.float32),
        "track_ids": r.track_ids,
        "root_peaks": r.root_peaks.astype(np.float32),
        "root_scores": r.root_scores.astype(np.float32),
        "voxel_index": r.voxel_index,
        "voxel_value": r.voxel_value,
        "voxel_joint": r.voxel_joint,
        "occlusion_weights": r.occlusion_weights.astype(np.float32),
        "occlusion_boxes": r.occlusion_boxes.astype(np.float32),
        "occlusion_depth": r.occlusion_depth.astype(np.float32),
    }


def _ms(times: list[float]) -> str:
    times = sorted(times)
    p95 = times[int(0.95 * (len(times) - 1))]
    return f"{1e3 * statistics.median(times):7.3f} {1e3 * p95:7.3f}"


def store_table(*, frames: int = 100, voxels: int = 50_000, people: int = 10, views: int = 5) -> str:
    records = [_record(f, voxels=voxels, people=people, views=views) for f in range(frames)]
    order = np.random.default_rng(0).permutation(frames).tolist()
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "results"
        t0 = time.perf_counter()
        with ResultsWriter(out, _meta(views)) as w:
            for r in records:
                w.write(r)
            w.finish()
        write_s = time.perf_counter() - t0
        size = (out / "frames.bin").stat().st_size / frames
        reader = open_results(out)
        reader.frame(0)
        reads = []
        for f in order:
            t = time.perf_counter()
            reader.frame(f)
            reads.append(time.perf_counter() - t)
        reader.close()

        npz = Path(tmp) / "npz"
        npz.mkdir()
        t0 = time.perf_counter()
        for r in records:
            np.savez(npz / f"{r.frame:06d}.npz", **_npz_arrays(r))  # type: ignore[arg-type]
        npz_write_s = time.perf_counter() - t0
        npz_size = sum(p.stat().st_size for p in npz.iterdir()) / frames
        npz_reads = []
        for f in order:
            t = time.perf_counter()
            with np.load(npz / f"{f:06d}.npz") as z:
                {k: z[k] for k in z.files}
            npz_reads.append(time.perf_counter() - t)
        encode = []
        for r in records[:20]:
            t = time.perf_counter()
            _encode(r)
            encode.append(time.perf_counter() - t)

    lines = [
        f"{frames} frames of {voxels} active voxels, {people} people, {views} views (warm page cache)",
        f"{'store':<28} {'bytes/frame':>11} {'write ms/frame':>14} {'read ms: median':>15} {'p95':>7}",
        f"{'frames.bin + index (ours)':<28} {size:11.0f} {1e3 * write_s / frames:14.2f} {_ms(reads):>23}",
        f"{'one .npz per frame':<28} {npz_size:11.0f} {1e3 * npz_write_s / frames:14.2f} {_ms(npz_reads):>23}",
        f"encoding one record: {_ms(encode)} ms (median, p95); write time includes fsync at finish",
    ]
    return "\n".join(lines)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--frames", type=int, default=100)
    parser.add_argument("--voxels", type=int, default=50_000)
    parser.add_argument("--people", type=int, default=10)
    parser.add_argument("--views", type=int, default=5)


def run(args: argparse.Namespace) -> str:
    return store_table(frames=args.frames, voxels=args.voxels, people=args.people, views=args.views)

"""Frames per second in this process, on 1 and on 2 local Dask workers, and what a chunk costs beyond its compute.

One synthetic detections session (``demo.write_synthetic_session``) is run three ways with the pipeline's own
pieces (``chunks.py``, ``executor.py``, ``serial.track_frame``), writing a real results store each time:

- in-process: every stage timed on its own (heatmaps from detections, 3D estimate with occlusion and
  appearance, tracking, writing the store);
- on a local cluster of 1 and of 2 worker processes (1 thread each), after every worker has built its state
  (weights, rig: ``warm-up``, reported apart). "worker compute" is the workers' own time in the chunks
  (``ChunkResult.compute_s``); "client" the serial tracking and writing here; "idle per chunk" is
  (workers x wall - worker compute) / chunks, the time a worker spent not computing, per chunk (scheduling,
  transfer, waiting at the end of the run for the last chunks), as a share of a chunk's compute.
- a round trip per chunk: a task that returns an already computed chunk's result, one at a time, which is
  scheduling plus transfer of one chunk's results (``result kB``) and nothing else.

On a machine of 2 cores the client's tracking and the two workers share the cores, so 2 workers gain less
than 2x here; docs/distributed.md has the scaling model for more machines.
"""

from __future__ import annotations

import argparse
import pickle
import statistics
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import torch

from ..chunks import ChunkResult, chunk_tasks, estimate_chunk, job_of, worker_state
from ..estimate import root_space
from ..executor import DaskExecutor, local_cluster
from ..io.results import ResultsWriter, RunMeta
from ..io.session import Session, load_session
from ..pipeline import PipelineConfig, default_frontend, estimate_frame, load_estimator
from ..serial import Serial, flush_frames, track_frame


@dataclass(frozen=True)
class Row:
    where: str
    chunk_frames: int
    wall_s: float
    stages_s: dict[str, float]
    idle_per_chunk_ms: float | None = None
    chunk_compute_ms: float | None = None


def _meta(session: Session, cfg: PipelineConfig) -> RunMeta:
    return RunMeta(
        session.name, session.cameras, root_space(session.space, cfg.estimator), frame_rate=session.frame_rate
    )


def in_process(session: Session, out: Path, cfg: PipelineConfig) -> Row:
    from ..pipeline import detection_heatmaps

    assert session.detections is not None
    torch.set_num_threads(cfg.threads)
    estimator, serial = load_estimator(cfg), Serial.start(cfg, session.frame_rate)
    stages = dict.fromkeys(("heatmaps", "3D estimate + occlusion", "tracking", "writing"), 0.0)
    start = time.perf_counter()
    with ResultsWriter(out, _meta(session, cfg)) as writer:
        inputs = detection_heatmaps(session.cameras, session.detections, range(session.num_frames))
        rig = None
        while True:
            t0 = time.perf_counter()
            item = next(inputs, None)
            t1 = time.perf_counter()
            stages["heatmaps"] += t1 - t0
            if item is None:
                break
            size = (item.heatmaps.shape[-1], item.heatmaps.shape[-2])
            rig = rig or estimator.rig(session.cameras, session.space, size)
            est = estimate_frame(estimator, rig, item, cfg)
            t2 = time.perf_counter()
            records = track_frame(serial, est)
            t3 = time.perf_counter()
            for record in records:
                writer.write(record)
            stages["3D estimate + occlusion"] += t2 - t1
            stages["tracking"] += t3 - t2
            stages["writing"] += time.perf_counter() - t3
        for record in flush_frames(serial):
            writer.write(record)
        writer.finish()
    return Row("in-process", session.num_frames, time.perf_counter() - start, stages)


def on_cluster(client, session: Session, out: Path, cfg: PipelineConfig, chunk_frames: int) -> tuple[Row, float]:
    job = job_of(session, cfg, default_frontend, threads=1)
    t0 = time.perf_counter()
    client.run(_warm, job)  # every worker loads the weights once
    client.run(estimate_chunk, chunk_tasks(job, session, 1)[0])  # ... and builds its rig tables
    tasks = chunk_tasks(job, session, chunk_frames)
    warm = time.perf_counter() - t0
    workers = len(client.nthreads())
    serial = Serial.start(cfg, session.frame_rate)
    compute = client_s = 0.0
    start = time.perf_counter()
    with ResultsWriter(out, _meta(session, cfg)) as writer:
        for result in DaskExecutor(client).map_ordered(estimate_chunk, tasks, name="bench"):
            compute += result.compute_s
            t = time.perf_counter()
            for est in result:
                for record in track_frame(serial, est):
                    writer.write(record)
            client_s += time.perf_counter() - t
        for record in flush_frames(serial):
            writer.write(record)
        writer.finish()
    wall = time.perf_counter() - start
    idle = (workers * wall - compute) / len(tasks)
    stages = {"worker compute": compute, "client (tracking + writing)": client_s}
    row = Row(
        f"{workers} worker{'s' * (workers > 1)}", chunk_frames, wall, stages, 1000 * idle, 1000 * compute / len(tasks)
    )
    return row, warm


def _warm(job) -> None:
    worker_state(job)


def _echo(result: ChunkResult) -> ChunkResult:
    return result


def round_trip_ms(client, result: ChunkResult, repeats: int = 20) -> float:
    """Median time (ms) to schedule a task that hands ``result`` back, one at a time."""
    [stored] = client.scatter([result])
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        client.submit(_echo, stored, pure=False).result()
        times.append(time.perf_counter() - t)
    return 1000 * statistics.median(times)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--frames", type=int, default=256)
    parser.add_argument("--chunk-frames", type=int, nargs="+", default=[16, 32, 64])


def run(args: argparse.Namespace) -> str:
    from distributed import Client

    from ..demo import write_synthetic_session

    cfg = PipelineConfig()
    with tempfile.TemporaryDirectory() as tmp:
        folder = write_synthetic_session(Path(tmp) / "bench", num_frames=args.frames, num_people=4, seed=0)
        session = load_session(folder)
        rows = [in_process(session, Path(tmp) / "in-process", cfg)]
        warm: dict[str, float] = {}
        trips: dict[int, tuple[float, float]] = {}
        for workers in (1, 2):
            with local_cluster(workers) as cluster, Client(cluster) as client:
                for k in args.chunk_frames if workers == 2 else args.chunk_frames[-1:]:
                    row, warm[f"{workers}-{k}"] = on_cluster(client, session, Path(tmp) / f"w{workers}-{k}", cfg, k)
                    rows.append(row)
                    if workers == 2:
                        job = job_of(session, cfg, default_frontend, threads=1)
                        result = estimate_chunk(chunk_tasks(job, session, k)[1])
                        trips[k] = (round_trip_ms(client, result), len(pickle.dumps(result)) / 1000)
    lines = [
        table(rows, session.num_frames, len(session.cameras)),
        "",
        "round trip per chunk (2 workers: schedule a task that returns one chunk's results, median of 20)",
        f"{'chunk frames':>12} {'round trip ms':>14} {'result kB':>10}",
    ]
    lines += [f"{k:>12} {ms:>14.1f} {kb:>10.0f}" for k, (ms, kb) in trips.items()]
    lines.append(
        f"warm-up per cluster (weights + rig on every worker, s): {', '.join(f'{v:.1f}' for v in warm.values())}"
    )
    return "\n".join(lines)


def table(rows: list[Row], frames: int, views: int) -> str:
    lines = [
        f"{frames} frames, {views} views, detections; torch threads: 2 in-process, 1 per worker",
        f"{'where':<11} {'chunk':>5} {'frames/s':>8} {'wall s':>6}  {'idle/chunk ms':>13} {'% of chunk':>10}"
        "  stages (s)",
    ]
    for r in rows:
        stages = ", ".join(f"{k} {v:.2f}" for k, v in r.stages_s.items())
        idle = pct = ""
        if r.idle_per_chunk_ms is not None and r.chunk_compute_ms:
            idle, pct = f"{r.idle_per_chunk_ms:.0f}", f"{100 * r.idle_per_chunk_ms / r.chunk_compute_ms:.1f}"
        lines.append(
            f"{r.where:<11} {r.chunk_frames:>5} {frames / r.wall_s:>8.2f} {r.wall_s:>6.1f}  {idle:>13} {pct:>10}"
            f"  {stages}"
        )
    return "\n".join(lines)

"""The paper's tracking ablation (Table 5) on synthetic sequences: which cues the tracker may use.

Rows: 3D poses only (location); Re-ID features fused with equal view weights; Re-ID fused with the occlusion
weights; everything. Each row tracks the same sequences (``sequences.make_sequence``: crowded, low cameras,
similar-looking people, crossings, meetings, short exits, missed people and ghost poses) and is scored with
per-joint CLEAR MOT (``metrics.tracking_scores``). "ms / frame" times what a row does per frame once the
feature maps exist: sampling Re-ID features, occlusion reasoning, fusing and linking.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass, replace

import numpy as np
import torch

from ..appearance import sample_features
from ..metrics import TrackingScores, tracking_scores
from ..occlusion import occlusion
from ..skeleton import ROOT
from ..tracking import Links, Tracker, TrackerConfig, backfill_ids
from ..tracks import NO_TRACK
from ..training.sequences import SequenceConfig, TrackingSequence, make_sequence, render_feature_maps

ROWS: dict[str, TrackerConfig] = {
    "3D poses": TrackerConfig(use_appearance=False, use_occlusion=False, use_location=True),
    "Re-ID": TrackerConfig(use_appearance=True, use_occlusion=False, use_location=False),
    "Re-ID + occlusion": TrackerConfig(use_appearance=True, use_occlusion=True, use_location=False),
    "Re-ID + occlusion + 3D poses": TrackerConfig(use_appearance=True, use_occlusion=True, use_location=True),
    # The same with the paper's per-track normalisation read literally (see tracking.LOCATION_NORMS).
    "all, location / track max": TrackerConfig(location_norm="max"),
}


@dataclass(frozen=True)
class AblationRow:
    """One row: its scores, and the mean and median time per frame (ms); the median is what a shared machine
    can measure reliably, the mean what a quiet one would report."""

    name: str
    scores: TrackingScores
    ms_mean: float
    ms_median: float
    switches_per_sequence: tuple[int, ...] = ()


def _step(tracker: Tracker, t: int, sequence: TrackingSequence, maps: torch.Tensor | None) -> Links:
    """One frame of one row: sample Re-ID features and reason about occlusion if the row uses them, then link."""
    config = tracker.config
    poses = sequence.detections[t]
    view_features = occ = None
    if config.use_appearance and maps is not None:
        view_features = sample_features(maps, sequence.cameras, poses.joints[:, ROOT])
        if config.use_occlusion:
            occ = occlusion(poses, sequence.cameras)
    return tracker.update(t, poses, view_features=view_features, occlusion=occ)


def track_rows(
    sequence: TrackingSequence, rows: dict[str, TrackerConfig]
) -> dict[str, tuple[list[np.ndarray], np.ndarray]]:
    """Track one sequence with every row's configuration in lockstep, so each frame's feature maps are rendered
    once and dropped after: per row, the predicted ids per frame and the ms each frame took (T,). A tentative
    track's poses get its id once it is confirmed (``tracking.backfill_ids``), as ``voxeltrack run`` records
    them."""
    trackers = {name: Tracker(config) for name, config in rows.items()}
    ids: dict[str, list[np.ndarray]] = {name: [] for name in rows}
    ms: dict[str, list[float]] = {name: [] for name in rows}
    needs_maps = any(config.use_appearance for config in rows.values())
    for t in range(sequence.num_frames):
        maps = render_feature_maps(sequence, t) if needs_maps else None
        for name, tracker in trackers.items():
            start = time.perf_counter()
            links = _step(tracker, t, sequence, maps)
            for frame, confirmed in backfill_ids({f: ids[name][f] for _, f, _ in links.backfill}, links).items():
                ids[name][frame] = confirmed
            ids[name].append(links.ids)
            ms[name].append(1000.0 * (time.perf_counter() - start))
    return {name: (ids[name], np.asarray(ms[name])) for name in rows}


def score(sequence: TrackingSequence, ids: list[np.ndarray]) -> TrackingScores:
    """Per-joint CLEAR MOT of predicted ids (one array per frame, aligned with the detections). A pose without a
    track (``NO_TRACK``: a tentative track's that died) is left out, as ``voxeltrack run`` leaves it out of its
    records."""
    gts = [sequence.gt(t) for t in range(sequence.num_frames)]
    kept = [i != NO_TRACK for i in ids]
    joints = [d.joints[k] for d, k in zip(sequence.detections, kept, strict=True)]
    return tracking_scores(
        [g[0] for g in gts], [g[1] for g in gts], [i[k] for i, k in zip(ids, kept, strict=True)], joints
    )


def run_ablation(
    seed: int = 0,
    *,
    num_sequences: int = 1,
    sequence: SequenceConfig | None = None,
    rows: dict[str, TrackerConfig] | None = None,
) -> list[AblationRow]:
    """Track ``num_sequences`` sequences (seeds ``seed``, ``seed + 1``, ...) with every row's configuration.

    Scores are pooled over sequences: MOTA and IDF1 averaged (over sequences and joints), ID switches summed;
    times over all frames.
    """
    rows = rows or ROWS
    seq_config = sequence or SequenceConfig()
    results: dict[str, list[tuple[TrackingScores, np.ndarray]]] = {name: [] for name in rows}
    for k in range(num_sequences):
        seq = make_sequence(seq_config, seed=seed + k)
        for name, (ids, ms) in track_rows(seq, rows).items():
            results[name].append((score(seq, ids), ms))
    table = []
    for name, runs in results.items():
        scores = [s for s, _ in runs]
        pooled = replace(
            scores[0],
            mota=float(np.mean([s.mota for s in scores])),
            idf1=float(np.mean([s.idf1 for s in scores])),
            id_switches=int(sum(s.id_switches for s in scores)),
            misses=int(sum(s.misses for s in scores)),
            false_positives=int(sum(s.false_positives for s in scores)),
            num_objects=int(sum(s.num_objects for s in scores)),
        )
        ms = np.concatenate([m for _, m in runs])
        per_sequence = tuple(s.id_switches for s in scores)
        table.append(AblationRow(name, pooled, float(ms.mean()), float(np.median(ms)), per_sequence))
    return table


def format_table(table: list[AblationRow]) -> str:
    lines = [
        f"{'cues':<30} {'MOTA':>7} {'IDF1':>7} {'ID sw':>6} {'ms mean':>8} {'ms median':>10}  ID sw per sequence",
        "-" * 94,
    ]
    for row in table:
        s = row.scores
        mota, idf1 = 100 * s.mota, 100 * s.idf1
        per = " ".join(str(n) for n in row.switches_per_sequence)
        lines.append(
            f"{row.name:<30} {mota:7.2f} {idf1:7.2f} {s.id_switches:6d} {row.ms_mean:8.2f} {row.ms_median:10.2f}  {per}"
        )
    return "\n".join(lines)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--sequences", type=int, default=1, help="number of sequences (seeds seed, seed+1, ...)")
    parser.add_argument("--people", type=int, default=10)
    parser.add_argument("--frames", type=int, default=500)


def run(args: argparse.Namespace) -> str:
    config = SequenceConfig(num_people=args.people, num_frames=args.frames)
    torch.set_num_threads(1)  # the per-frame work is tiny; threads only add overhead
    table = run_ablation(args.seed, num_sequences=args.sequences, sequence=config)
    header = (
        f"{args.sequences} sequence(s) x {args.frames} frames at {config.fps:g} fps, {args.people} people, "
        f"{config.num_cameras} cameras, seed {args.seed}"
    )
    return "\n".join([header, format_table(table)])

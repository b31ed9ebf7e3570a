"""Close groups over time: the whole method, estimation and tracking, on sequences that look like a Shelf capture
(``voxeltrack bench groups``).

The single-frame development sets (``devsets.py``) score the 3D stage; a Shelf capture is judged on tracks as
well (per-joint MOTA, IDF1, ID switches), and its failures are stretches where people stand within a metre of
each other. Each sequence here: the Shelf rig and the space the pipeline fits to it, four people walking and
meeting (``training.sequences``: at a waypoint most go and stand next to someone, 0.4-0.7 m apart), each body
going from one posture to the next every 1-3 s (``synthetic.sample_motions``; postures weighted towards
interaction), realistic detector failures in image pixels (``Corruption.realistic``), the detections grouped
into people or ungrouped (the paper's bottom-up input). Every frame goes through what
``voxeltrack run`` does with a detections session (``pipeline.detection_heatmaps``, ``estimate_frame``,
``track_frame``, default settings). Everyone is in the space for the whole sequence.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ..camera import Camera
from ..continuity import ContinuityConfig
from ..coverage import fit_space
from ..despike import DespikeConfig
from ..estimate import PoseEstimator
from ..failures import FailureScores, failure_scores, match_poses, pcp_all
from ..gaps import GapConfig, fill_gaps
from ..io.detections import Detections, FrameDetections, ungrouped
from ..metrics import TrackingScores, tracking_scores
from ..paths import default_shared
from ..pipeline import PipelineConfig, detection_heatmaps, estimate_frame, load_estimator
from ..serial import Serial, flush_frames, track_frame
from ..tracks import Tracks
from ..training.sequences import SequenceConfig, make_sequence, place_bodies
from ..training.synthetic import Corruption, corrupt, frame_detections, sample_motions
from ..training.synthetic.cameras import RigArrays
from ..volume import Space
from .devsets import DEV_SEED, INTERACTION, shelf_cameras

FRAME_RATE = 25.0  # the sequences' (``group_sequence``), as Shelf's


@dataclass(frozen=True)
class GroupSequence:
    """World mm; ``truth`` (T, N, J, 3) every person in every frame; ``views[v]`` camera v's detections."""

    name: str
    cameras: tuple[Camera, ...]
    space: Space
    truth: np.ndarray
    views: tuple[Detections, ...]


def group_sequence(
    cameras: list[Camera],
    *,
    grouped: bool,
    seed: int,
    num_frames: int = 150,
    num_people: int = 4,
    corruption: Corruption | None = None,
) -> GroupSequence:
    """A sequence of ``num_people`` walking and meeting in the middle 3.5 m of the space fitted to ``cameras``,
    at 25 fps (``training.sequences`` walks with most waypoints a meeting, nobody leaving); the detector's
    failures ``corruption`` (default ``Corruption.realistic()``)."""
    corruption = Corruption.realistic() if corruption is None else corruption
    space = fit_space(cameras)[0]
    config = SequenceConfig(
        num_people=num_people,
        num_frames=num_frames,
        space_mm=3500.0,
        meet_probability=0.8,
        meet_seconds=(2.0, 5.0),
        exit_probability=0.0,
        speed_mm_s=(500.0, 1000.0),
    )
    walks = make_sequence(config, seed=DEV_SEED + seed)
    rng = np.random.default_rng(DEV_SEED + seed)
    bodies = sample_motions(rng, num_people, num_frames, activities=INTERACTION)  # (T, N, J, 3), limbs moving
    truth = place_bodies(bodies, walks.positions, space.center)
    rig = RigArrays.of(cameras)
    V = len(cameras)
    frames: list[dict[int, FrameDetections]] = [{} for _ in cameras]
    for t in range(num_frames):
        points = truth[t].reshape(-1, 3)
        pixels, depth, in_view = rig.project(points)
        shape = (V, num_people, -1)
        det = corrupt(
            rng,
            corruption,
            pixels.reshape(*shape, 2),
            depth.reshape(shape),
            in_view.reshape(shape),
            image_sizes=rig.image_size,
            heatmap_scale=np.full((V, 2), 4.0),
        )
        views, _ = frame_detections(rng, det.keypoints, det.false_blobs, V, det.split)
        for v in range(V):
            frames[v][t] = views[v] if grouped else ungrouped(views[v])
    detections = tuple(Detections(c.name, c.image_size, frames[v]) for v, c in enumerate(cameras))
    name = f"shelf rig, {num_people} people meeting, seed {seed}"
    return GroupSequence(name, tuple(cameras), space, truth, detections)


@dataclass(frozen=True)
class LossBreakdown:
    """Where per-joint MOTA's errors come from, each a share of the true joints (the per-joint CLEAR MOT's
    denominator). Poses are paired with true people as ``failures.match_poses`` pairs them (MPJPE under 500 mm).
    ``missed``: joints of true people no pose was paired with (each a miss); ``extra``: joints of poses paired
    with nobody (duplicates and ghosts, each a false positive); ``far``: joints of paired poses over
    ``metrics.tracking_scores``' 150 mm (a miss and, unless it lands on someone else, a false positive).
    ``id_changes``: frames in which a true person's paired pose carried another track id than the last pose
    paired with them (a track that died and a new id took the person up, or two tracks swapping people); the
    per-joint switches that remain are joints matched to a neighbour's pose."""

    missed: float
    extra: float
    far: float
    id_changes: int


def loss_breakdown(
    truth: list[np.ndarray], predicted: list[np.ndarray], ids: list[np.ndarray], *, joint_mm: float = 150.0
) -> LossBreakdown:
    """``truth[t]`` (N, J, 3), ``predicted[t]`` (P, J, 3) world mm with track ``ids[t]`` (P,)."""
    missed = extra = far = total = changes = 0
    last_id: dict[int, int] = {}
    for gt, pred, tid in zip(truth, predicted, ids, strict=True):
        total += gt.shape[0] * gt.shape[1]
        pairs = match_poses(pred, gt)
        missed += (len(gt) - len(pairs)) * gt.shape[1]
        extra += (len(pred) - len(pairs)) * gt.shape[1]
        for p, g in pairs:
            far += int((np.linalg.norm(pred[p] - gt[g], axis=-1) > joint_mm).sum())
            changes += int(g in last_id and last_id[g] != int(tid[p]))
            last_id[g] = int(tid[p])
    share = 1.0 / max(total, 1)
    return LossBreakdown(missed * share, extra * share, far * share, changes)


@dataclass(frozen=True)
class GroupResult:
    failures: FailureScores
    pcp: float
    tracking: TrackingScores
    num_ids: int
    ms: float  # mean per frame, estimation and tracking
    loss: LossBreakdown | None = None


def evaluate(
    sequence: GroupSequence, config: PipelineConfig | None = None, estimator: PoseEstimator | None = None
) -> GroupResult:
    """The sequence through the method as ``voxeltrack run`` runs it, scored against the truth. ``estimator``:
    ``pipeline.load_estimator(config)`` when not given."""
    cfg = config or PipelineConfig()
    estimator = estimator or load_estimator(cfg)
    by_name = {d.camera: d for d in sequence.views}
    T = len(sequence.truth)
    serial = Serial.start(cfg, FRAME_RATE)
    frames, elapsed = [], 0.0
    rig = None
    for item in detection_heatmaps(sequence.cameras, by_name, range(T)):
        if rig is None:
            rig = estimator.rig(sequence.cameras, sequence.space, (item.heatmaps.shape[-1], item.heatmaps.shape[-2]))
        start = time.perf_counter()
        frames += [r.frame_tracks() for r in track_frame(serial, estimate_frame(estimator, rig, item, cfg))]
        elapsed += time.perf_counter() - start
    frames += [r.frame_tracks() for r in flush_frames(serial)]
    tracks = fill_gaps(Tracks(tuple(frames)), FRAME_RATE, cfg.gaps)  # what tracks.json holds
    predicted, ids = [ft.joints for ft in tracks], [ft.ids for ft in tracks]
    truth = list(sequence.truth)
    true_ids = [np.arange(1, len(g) + 1) for g in truth]
    return GroupResult(
        failures=failure_scores(predicted, truth),
        pcp=pcp_all(predicted, truth),
        tracking=tracking_scores(true_ids, truth, ids, predicted),
        num_ids=len({int(i) for frame in ids for i in frame}),
        ms=1000.0 * elapsed / max(T, 1),
        loss=loss_breakdown(truth, predicted, ids),
    )


def table(rows: list[tuple[str, str, GroupResult]]) -> str:
    head = (
        f"{'sequence':36s} {'input':9s} {'med':>5s} {'p90':>6s} {'>100':>5s} {'conf':>5s} {'dup':>5s} {'ghost':>5s} "
        f"{'miss':>5s} {'PCP3D':>5s} {'MOTA':>5s} {'IDF1':>5s} {'IDsw':>5s} {'ids':>4s} {'ms':>6s}"
    )
    lines = [head, "-" * len(head)]
    for name, grouping, r in rows:
        f, t = r.failures, r.tracking
        lines.append(
            f"{name:36s} {grouping:9s} {f.median:5.1f} {f.p90:6.1f} {100 * f.over_100:5.1f} {100 * f.confusion:5.1f} "
            f"{100 * f.duplicates:5.1f} {100 * f.ghosts:5.1f} {100 * f.misses:5.1f} {100 * r.pcp:5.1f} "
            f"{100 * t.mota:5.1f} {100 * t.idf1:5.1f} {t.id_switches:5d} {r.num_ids:4d} {r.ms:6.1f}"
        )
    lines.append(
        "med(ian), p90: mm over matched joints; >100: % of matched joints over 100 mm; conf: % nearer another "
        "person's same joint; dup / ghost / miss: % of true poses; PCP3D: every true pose an actor; MOTA, IDF1: "
        "per-joint CLEAR MOT at 150 mm, averaged over joints; IDsw: summed over joints; ids: track ids used "
        "(the truth has one per person); ms: mean per frame, estimation and tracking"
    )
    head = f"{'sequence':36s} {'input':9s} {'FN':>6s} {'FP':>6s} {'missed':>6s} {'extra':>6s} {'far':>6s} {'idchg':>5s}"
    lines += ["", "Where MOTA's errors come from (% of true joints):", head, "-" * len(head)]
    for name, grouping, r in rows:
        t, b = r.tracking, r.loss
        if b is None:
            continue
        lines.append(
            f"{name:36s} {grouping:9s} {100 * t.misses / max(t.num_objects, 1):6.2f} "
            f"{100 * t.false_positives / max(t.num_objects, 1):6.2f} {100 * b.missed:6.2f} {100 * b.extra:6.2f} "
            f"{100 * b.far:6.2f} {b.id_changes:5d}"
        )
    lines.append(
        "FN, FP: per-joint misses and false positives (with IDsw, 100 - MOTA); missed: joints of true people no "
        "pose was paired with (MPJPE < 500 mm); extra: joints of poses paired with nobody (duplicates, ghosts); "
        "far: paired poses' joints over 150 mm; idchg: frames a person's paired pose carried another track id "
        "than before (fragments, swaps)"
    )
    return "\n".join(lines)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seeds", type=int, default=2, help="sequences per input (seeds 0, 1, ...)")
    parser.add_argument("--frames", type=int, default=150)
    parser.add_argument("--shared", type=Path, default=None, help="the shared folder (default: ../shared)")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--no-continuity", action="store_true", help="without the continuity stage (continuity.py)")
    parser.add_argument("--no-despike", action="store_true", help="without the spike filter (despike.py)")
    parser.add_argument("--no-gaps", action="store_true", help="without short gaps filled (gaps.py)")


def run(args: argparse.Namespace) -> str:
    torch.set_num_threads(args.threads)
    shared = args.shared or default_shared()
    cameras = shelf_cameras(shared if shared.is_dir() else None)
    if cameras is None:
        return "no Shelf calibration at hand"
    config = PipelineConfig(
        threads=args.threads,
        continuity=ContinuityConfig(enabled=not args.no_continuity),
        despike=DespikeConfig(enabled=not args.no_despike),
        gaps=GapConfig(max_gap_s=0.0) if args.no_gaps else GapConfig(),
    )
    estimator = load_estimator(config)  # the weights once for all sequences
    rows = []
    for seed in range(args.seeds):
        for grouping in ("grouped", "ungrouped"):
            seq = group_sequence(cameras, grouped=grouping == "grouped", seed=seed, num_frames=args.frames)
            rows.append((seq.name, grouping, evaluate(seq, config, estimator)))
    return table(rows)

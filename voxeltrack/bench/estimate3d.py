"""Benchmark of the 3D stage: accuracy on a held-out synthetic set and where the time goes (the paper's Table 4).

Evaluation scenes come from a seed and rigs never used in training (random rigs drawn from a separate seed
stream, and the pizza demo rig where ../shared is present), with the default detector corruption. Accuracy uses
the VoxelPose Panoptic protocol (``metrics.ap_mpjpe``) over people whose root at least two views see.
"""

from __future__ import annotations

import argparse
import resource
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Literal

import numpy as np
import torch

from ..camera import Camera, project_rig, triangulate
from ..checkpoint import load_weights, resolution_jen_path
from ..estimate import EstimatorConfig, PoseEstimator, apply_root_rule
from ..io.detections import ungrouped
from ..jen import JEN
from ..metrics import ap_mpjpe, paper15_to_shelf14, pcp3d
from ..skeleton import ROOT
from ..training.synthetic import Corruption, Scene, floor_space, make_scene, random_rig, sample_poses
from ..volume import Space

# Seeds far from training's (0 and up): a held-out stream of rigs and scenes.
EVAL_SEED = 1_000_003


@dataclass(frozen=True)
class EvalSet:
    name: str
    cameras: tuple[Camera, ...]
    space: Space
    scenes: tuple[Scene, ...]


def held_out_set(
    *,
    num_frames: int = 30,
    num_people: int = 4,
    num_cameras: int = 5,
    space_size: Sequence[float] = (10000.0, 10000.0, 4000.0),
    seed: int = EVAL_SEED,
    corruption: Corruption | None = None,
) -> EvalSet:
    """Scenes of ``num_people`` people on a random rig of ``num_cameras`` drawn from the held-out seed."""
    rng = np.random.default_rng(seed)
    cameras = tuple(random_rig(rng, space_size=space_size, num_cameras=num_cameras))
    space = floor_space(space_size)
    scenes = _scenes(rng, cameras, space, num_frames, num_people, corruption or Corruption.default())
    return EvalSet(f"random rig (seed {seed}), {num_cameras} views", cameras, space, scenes)


def _scenes(
    rng: np.random.Generator,
    cameras: Sequence[Camera],
    space: Space,
    num_frames: int,
    num_people: int,
    corruption: Corruption,
) -> tuple[Scene, ...]:
    poses = sample_poses(rng, num_frames * num_people)
    return tuple(
        make_scene(
            rng,
            cameras,
            space,
            num_people=num_people,
            corruption=corruption,
            poses=poses[i * num_people : (i + 1) * num_people],
        )
        for i in range(num_frames)
    )


def rig_set(
    name: str,
    cameras: Sequence[Camera],
    space: Space,
    *,
    num_frames: int = 30,
    num_people: int = 4,
    seed: int = EVAL_SEED,
) -> EvalSet:
    rng = np.random.default_rng(seed)
    scenes = _scenes(rng, cameras, space, num_frames, num_people, Corruption.default())
    return EvalSet(name, tuple(cameras), space, scenes)


@dataclass(frozen=True)
class EvalResult:
    ap: dict[int, float]
    mpjpe: float
    recall_500: float
    pcp: float  # PCP3D, all true poses (see ``evaluate``)
    ms: dict[str, float]  # median per frame per stage
    arn_ms_per_person: float
    peak_rss_mb: float


def _heatmap_size(scene: Scene) -> tuple[int, int]:
    return int(scene.heatmaps.shape[-1]), int(scene.heatmaps.shape[-2])


def evaluate(estimator: PoseEstimator, data: EvalSet) -> EvalResult:
    rig = estimator.rig(data.cameras, data.space, _heatmap_size(data.scenes[0]))
    preds, scores, gts = [], [], []
    timings: dict[str, list[float]] = {}
    per_person: list[float] = []
    # The heatmaps show a bottom-up detector's peaks: the refinement gets them ungrouped (the paper's input).
    views = [tuple(ungrouped(v) for v in scene.detections) or None for scene in data.scenes]
    estimator.estimate(rig, apply_root_rule(data.scenes[0].heatmaps.clone()), views=views[0])  # warm-up
    for scene, frame_views in zip(data.scenes, views, strict=True):
        heatmaps = apply_root_rule(scene.heatmaps.clone())
        est = estimator.estimate(rig, heatmaps, views=frame_views)
        preds.append(est.poses.joints)
        scores.append(est.poses.scores)
        seen = scene.visible[:, :, ROOT].sum(0) >= 2
        gts.append(scene.poses[seen])
        for k, v in est.timings_ms.items():
            timings.setdefault(k, []).append(v)
        if len(est.poses):
            per_person.append(est.timings_ms["arn"] / len(est.poses))
    result = ap_mpjpe(preds, scores, gts)
    ms = {k: float(np.median(v)) for k, v in timings.items()}
    # PCP3D by the Shelf/Campus protocol, with every true pose its own actor: the share of correct limbs over
    # all the people, each matched to its best prediction.
    actors = np.full((sum(len(g) for g in gts), len(gts), 14, 3), np.nan)
    a = 0
    for t, g in enumerate(gts):
        for pose in g:
            actors[a, t] = paper15_to_shelf14(pose[None])[0]
            a += 1
    pcp = float(np.nanmean(pcp3d(actors, preds).per_actor)) if a else float("nan")
    ms["total"] = float(np.median(np.sum([timings[k] for k in timings], axis=0)))
    return EvalResult(
        ap={k: 100 * v for k, v in result.ap.items()},
        mpjpe=result.mpjpe,
        recall_500=100 * result.recall_500,
        pcp=100 * pcp,
        ms=ms,
        arn_ms_per_person=float(np.median(per_person)) if per_person else float("nan"),
        peak_rss_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
    )


def table(rows: list[tuple[str, EvalResult]]) -> str:
    head = (
        f"{'configuration':<44} {'AP25':>6} {'AP50':>6} {'AP100':>6} {'MPJPE':>8} {'rec500':>7} {'PCP3D':>6} "
        f"{'volume':>7} {'JEN':>7} {'peaks':>6} {'ARN':>7} {'ARN/p':>6} {'refine':>7} {'total':>7} {'RSS MB':>7}"
    )
    lines = [head, "-" * len(head)]
    for name, r in rows:
        lines.append(
            f"{name:<44} {r.ap[25]:6.2f} {r.ap[50]:6.2f} {r.ap[100]:6.2f} {r.mpjpe:6.2f}mm {r.recall_500:7.2f} "
            f"{r.pcp:6.1f} "
            f"{r.ms['volume']:7.1f} {r.ms['jen']:7.1f} {r.ms['peaks']:6.1f} {r.ms['arn']:7.1f} "
            f"{r.arn_ms_per_person:6.1f} {r.ms.get('refine', 0.0):7.1f} {r.ms['total']:7.1f} {r.peak_rss_mb:7.0f}"
        )
    lines.append("times: median ms per frame on this CPU; ARN/p: ARN ms per detected person")
    return "\n".join(lines)


def stage_table(
    estimator: PoseEstimator,
    *,
    num_frames: int = 30,
    court: bool = True,
    resolutions: bool = True,
    threads: int = 2,
) -> str:
    """The benchmark table: the default coarse-to-fine configuration, the paper's volume resolutions with
    dense and sparse JEN, and a 30 m x 17 m court with 8 cameras and 10 people."""
    torch.set_num_threads(threads)
    room = held_out_set(num_frames=num_frames)
    base = estimator.config
    rows: list[tuple[str, EvalResult]] = []

    def with_config(cfg: EstimatorConfig, jen: JEN | None = None) -> PoseEstimator:
        return PoseEstimator(jen or estimator.jen, estimator.arn, cfg)

    modes: tuple[Literal["sparse", "dense"], ...] = ("sparse", "dense")
    for mode in modes:
        cfg = replace(base, jen_mode=mode)
        label = f"room 10x10x4 m, 5 views, 4 people, JEN {mode} @{base.root_voxel_mm:.0f}"
        rows.append((label, evaluate(with_config(cfg), room)))
    if resolutions:
        for shape in ((160, 160, 64), (120, 120, 48), (80, 80, 32)):
            voxel = 10000.0 / shape[0]
            # A JEN trained for this voxel size where one ships; else the 200 mm one (which does not carry over).
            path = resolution_jen_path(voxel)
            jen = load_weights(path)[0] if path.is_file() else None
            for mode in modes:
                cfg = replace(base, jen_mode=mode, root_voxel_mm=voxel)
                few = replace(room, scenes=room.scenes[: max(3, num_frames // 5)])
                label = f"room, JEN {mode} at {shape[0]}x{shape[1]}x{shape[2]}" + ("" if jen else " (200 mm JEN)")
                rows.append((label, evaluate(with_config(cfg, jen), few)))
    if court:
        court_set = held_out_set(
            num_frames=max(5, num_frames // 2), num_people=10, num_cameras=8, space_size=(30000, 17000, 4000)
        )
        rows.append(("court 30x17x4 m, 8 views, 10 people, JEN sparse", evaluate(estimator, court_set)))
        return "\n".join([table(rows), court_ratio(estimator, room, court_set), noise_line(room, court_set)])
    return "\n".join([table(rows), noise_line(room)])


def noise_line(*sets: EvalSet) -> str:
    noise = Corruption.default().pixel_noise
    parts = []
    for data, name in zip(sets, ("room", "court"), strict=False):
        mean, median = keypoint_noise_error(data, noise)
        parts.append(f"{name} {mean:.1f} mm (median {median:.1f})")
    return (
        f"keypoint noise alone ({noise} heatmap px), the true joints triangulated from every view that sees them: "
        + ", ".join(parts)
    )


def keypoint_noise_error(data: EvalSet, pixel_noise: float, *, seed: int = 0) -> tuple[float, float]:
    """(mean, median) mm error of the true joints triangulated (DLT) from their projections plus Gaussian noise
    of ``pixel_noise`` heatmap px, in every view that sees them: what plain triangulation reaches at the set's
    keypoint noise alone when it knows which blob is which joint of whom, before occlusion, swaps or missed
    joints. A reference, not a bound: priors can beat DLT where two nearly parallel rays see a joint."""
    rng = np.random.default_rng(seed)
    errors = []
    for scene in data.scenes:
        points = scene.poses.reshape(-1, 3)
        pixels, _, seen = project_rig(data.cameras, torch.from_numpy(points))
        h, w = scene.heatmaps.shape[-2:]
        scale = np.array([[c.image_size[0] / w, c.image_size[1] / h] for c in data.cameras])[:, None, :]
        noisy = pixels.numpy() + rng.normal(0.0, pixel_noise, pixels.shape) * scale
        out = triangulate(data.cameras, noisy, seen.numpy())
        found = ~np.isnan(out[:, 0])
        errors.append(np.linalg.norm(out[found] - points[found], axis=-1))
    e = np.concatenate(errors)
    return float(e.mean()), float(np.median(e))


def court_ratio(estimator: PoseEstimator, room: EvalSet, court: EvalSet, *, rounds: int = 5) -> str:
    """The court's cost per frame over the room's, timed in alternating rounds: the machine's speed drifts
    between the table's rows (by up to 1.4x here), which a ratio of two rows would take for the method's."""
    times: dict[str, list[float]] = {"room": [], "court": []}
    for _ in range(rounds):
        for name, data in (("room", room), ("court", court)):
            times[name].append(time_only(estimator, data, repeats=1)["total"])
    r, c = float(np.median(times["room"])), float(np.median(times["court"]))
    return f"court / room, {rounds} alternating rounds: {c:.1f} / {r:.1f} ms per frame = {c / r:.2f}x (target <= 3x)"


def generalisation(estimator: PoseEstimator, data_dir: Path, *, num_frames: int = 20) -> str:
    """Accuracy on the real rigs the weights were trained on and on real rigs held out of training, with the
    same held-out scene seed: does the model carry over to a rig it has not seen?"""
    from ..coverage import fit_space
    from ..training.default_run import TRAIN_RIGS
    from ..training.synthetic import real_rigs, real_space
    from .real import pizza_demo_session

    rows: list[tuple[str, EvalResult]] = []
    for name, cams in real_rigs(data_dir.parent).items():
        tag = "trained on" if name in TRAIN_RIGS else "held out"
        rows.append(
            (
                f"{name} rig ({tag}), 4 people",
                evaluate(estimator, rig_set(name, cams, real_space(name), num_frames=num_frames)),
            )
        )
    if (data_dir / "pizza_demo").is_dir():
        import tempfile

        from ..io.calibration import load_calibration

        with tempfile.TemporaryDirectory() as tmp:
            folder = pizza_demo_session(data_dir, Path(tmp) / "pizza")
            pizza_cams = list(load_calibration(folder / "calibration.json").cameras)
        space, _ = fit_space(pizza_cams)
        rows.append(
            (
                "pizza rig (held out), 4 people",
                evaluate(estimator, rig_set("pizza", pizza_cams, space, num_frames=num_frames)),
            )
        )
    rows.append(("random rig (held out), 4 people", evaluate(estimator, held_out_set(num_frames=num_frames))))
    return table(rows)


def time_only(estimator: PoseEstimator, data: EvalSet, repeats: int = 3) -> dict[str, float]:
    rig = estimator.rig(data.cameras, data.space, _heatmap_size(data.scenes[0]))
    hm = [apply_root_rule(s.heatmaps.clone()) for s in data.scenes]
    views = [tuple(ungrouped(v) for v in s.detections) or None for s in data.scenes]
    out: dict[str, list[float]] = {}
    for _ in range(repeats):
        for h, frame_views in zip(hm, views, strict=True):
            t = time.perf_counter()
            estimator.estimate(rig, h, views=frame_views)
            out.setdefault("total", []).append((time.perf_counter() - t) * 1000)
    return {k: float(np.median(v)) for k, v in out.items()}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--frames", type=int, default=30, help="held-out frames (the dev sets take at most 20)")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--weights", type=Path, default=None, help="3D model weights (default: the shipped ones)")
    parser.add_argument("--devsets", action="store_true", help="only the development sets' table")
    parser.add_argument("--shared", type=Path, default=None, help="the shared data folder (default: ../shared)")


def run(args: argparse.Namespace) -> str:
    """The stage table and, where ../shared has the real rigs, the generalisation table; then the dev sets."""
    from ..paths import default_shared
    from . import devsets

    estimator = PoseEstimator(*load_weights(args.weights)[:2])
    parts = []
    if not args.devsets:
        parts += [stage_table(estimator, num_frames=args.frames, threads=args.threads), ""]
        data = default_shared() / "data"
        if data.is_dir():
            parts += [generalisation(estimator, data, num_frames=max(5, args.frames // 2)), ""]
    shared = args.shared or default_shared()
    parts.append(devsets.devsets_table(estimator, shared if shared.is_dir() else None, num_frames=min(args.frames, 20)))
    return "\n".join(parts)

"""3D pose estimation for one frame: heatmaps -> root volume -> JEN -> root peaks -> ARN -> poses.

Coarse to fine, so that cost follows the people and the views rather than the volume of the space:

- Root volume: the capture space at ``root_voxel_mm`` (200 mm). Each view's heatmaps are first max-pooled by
  a factor of its own (a voxel's projected size there, computed once per rig), so a joint's blob is about a
  voxel wide at that scale in every view and sampling voxel centres cannot miss it. One channel (the max
  over joints) is back-projected at every voxel (sampling locations computed once per rig); only voxels that
  pass the threshold get all 15 channels.
  JEN (sparse by default) runs on those active voxels; 3D NMS on its root channel gives the people.
- Per person, ARN's 2 m cube at 125 mm (see ``arn.py``) and per-joint windows of 300, 100 and 40 mm
  (``heatmap_windows_mm``) are sampled from the heatmaps directly at their own points: nothing is ever computed
  at 62.5 mm or finer over the whole space.

Root rule, for every input (synthetic training included): the root (mid-hip) channel of the input heatmaps is the
max of the two hip channels (``apply_root_rule``); detectors without a mid-hip need nothing else, and the 3D
networks learn to put the root between the hips.
"""

from __future__ import annotations

import copy
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np
import torch

from .arn import ARN, ARNConfig, cube_offsets, index_to_offset, soft_argmax3d
from .camera import Camera
from .cubes import sample_cubes, sample_windows, window_inputs
from .io.detections import FrameDetections
from .jen import JEN
from .peaks import PeakConfig, find_peaks
from .poses import Poses3D
from .precision import Precision, compute_dtype
from .refine import RefineConfig, join_halves, refine, unsupported_apart
from .skeleton import NUM_JOINTS, ROOT, J
from .volume import (
    ACTIVE_THRESHOLD,
    FootprintCells,
    SamplingGrid,
    Space,
    backproject,
    bilinear,
    footprint_cells,
    pool_factors,
    pool_views,
    reach_counts,
    sampling_grid,
)


@dataclass(frozen=True)
class EstimatorConfig:
    """Settings of the 3D stage. Why each default is what it is, with its measurements and their commands:
    docs/method.md ("The 3D stage, coarse to fine")."""

    root_voxel_mm: float = 200.0  # voxel of the root volume over the capture space
    max_pool: int = 32  # largest per-view max-pool factor (see ``pool_factors``)
    window_passes: int = 2  # "learned" ARN step 2: passes, each from the last one's output
    window_mode: Literal["learned", "heatmap"] = "heatmap"  # ARN step 2: the window network, or the integral
    window_beta: float = 50.0  # "heatmap" step 2: soft-argmax of this times the joint's own heatmap
    heatmap_windows_mm: tuple[float, ...] = (300.0, 100.0, 40.0)  # "heatmap" step 2: one pass per window size
    heatmap_window_voxels: int = 6  # points a side of each window (60, 20, 8 mm apart)
    cube_sharpness: float = 4.0  # ARN step 1 at inference: soft-argmax of this times the cube logits (training: 1)
    min_views: int = 2  # a root voxel needs at least this many views that see it
    min_hits: int = 2  # ... and a blob (>= ``threshold``) at its projection in at least this many views
    min_hit_fraction: float = 0.5  # ... and in at least this share of the views that see it
    threshold: float = ACTIVE_THRESHOLD  # a view's heatmap value that counts as a blob
    jen_mode: Literal["sparse", "dense"] = "sparse"  # JEN on the active voxels, or on the scattered volume
    peaks: PeakConfig = field(default_factory=PeakConfig)  # 3D NMS of JEN's root channel
    peak_window_mm: float = 600.0  # width of the root NMS window (``peaks.kernel``), at any root voxel size
    arn: ARNConfig = field(default_factory=ARNConfig)  # ARN's cube and networks (``arn.py``)
    refine: RefineConfig = field(default_factory=RefineConfig)  # after ARN, with the frame's 2D detections
    keep_unsupported: bool = False  # return the poses the refinement found no support for, as ``supported`` False
    precision: Precision = "auto"  # the networks' arithmetic (``precision.py``): bfloat16 on CPUs with AMX


def apply_root_rule(heatmaps: torch.Tensor) -> torch.Tensor:
    """In place: the root channel of (V, J, h, w) heatmaps becomes the max of the hip channels. Returns it."""
    torch.maximum(heatmaps[:, J["l_hip"]], heatmaps[:, J["r_hip"]], out=heatmaps[:, ROOT])
    return heatmaps


@dataclass(frozen=True)
class Rig:
    """What a rig needs once, not per frame: the root volume's space, its sampling locations and per-voxel
    thresholds, for the ``EstimatorConfig`` it was made with (``PoseEstimator.rig``)."""

    cameras: tuple[Camera, ...]
    space: Space  # the capture space
    root_space: Space  # the same box at root_voxel_mm
    # The root-volume voxel centres that at least ``min_views`` views see, (V, N, 2), stored point by point.
    root_grid: SamplingGrid
    root_cells: FootprintCells  # their footprints in each view's heatmaps pooled by ``root_pool``
    root_index: torch.Tensor  # (N,) their linear indices in ``root_space``
    root_min_sum: torch.Tensor  # (N,) the sum over views at which each one's mean reaches the threshold
    root_min_hits: torch.Tensor  # (N,) how many views must have a blob at each one (``min_hits``, ``min_hit_fraction``)
    heatmap_size: tuple[int, int]  # (w, h) of the heatmaps this rig was set up for
    root_pool: tuple[int, ...]  # per view: max-pool factor of the heatmaps for the root volume
    cube_pool: tuple[int, ...]  # per view: the same for ARN's cubes


def root_space(space: Space, config: EstimatorConfig) -> Space:
    """The root volume's space: the capture space ``space`` at ``config.root_voxel_mm``. Its voxel indices are
    the ones estimates and the results store use."""
    return Space.with_voxel_size(space.center, space.size, config.root_voxel_mm, R_world_space=space.R_world_space)


def make_rig(cameras: Sequence[Camera], space: Space, config: EstimatorConfig, heatmap_size: tuple[int, int]) -> Rig:
    if len(cameras) > 255:
        raise ValueError(f"{len(cameras)} cameras: the root volume counts views in uint8, at most 255")
    root = root_space(space, config)
    grid = sampling_grid(cameras, root.voxel_centers(torch.float64).reshape(-1, 3))
    count = grid.seen.sum(0)
    index = torch.nonzero(count >= config.min_views).squeeze(1)
    count = count[index]
    cube_mm = config.arn.cube_mm / config.arn.cube_voxels
    root_grid = SamplingGrid(grid=grid.grid[:, index], seen=grid.seen[:, index]).point_major()
    root_pool = pool_factors(cameras, space, heatmap_size, config.root_voxel_mm, config.max_pool)
    w, h = heatmap_size
    return Rig(
        cameras=tuple(cameras),
        space=space,
        root_space=root,
        root_grid=root_grid,
        root_cells=footprint_cells(root_grid, [(-(-h // k), -(-w // k)) for k in root_pool]),
        root_index=index,
        root_min_sum=config.threshold * count.float(),
        root_min_hits=torch.ceil(config.min_hit_fraction * count - 1e-6).clamp(min=config.min_hits).to(torch.uint8),
        heatmap_size=heatmap_size,
        root_pool=root_pool,
        cube_pool=pool_factors(cameras, space, heatmap_size, cube_mm, config.max_pool),
    )


@dataclass(frozen=True)
class Estimate:
    """One frame's estimate and the intermediates the viewer shows. World mm throughout."""

    poses: Poses3D
    root_peaks: np.ndarray  # (K, 3) world mm, every NMS peak above the threshold (K = len(poses))
    root_scores: np.ndarray  # (K,)
    voxel_coords: np.ndarray  # (A, 3) int, indices into root_space of the active voxels
    voxel_values: np.ndarray  # (A,) max over joints of the (thresholded) feature
    voxel_joint: np.ndarray  # (A,) argmax joint
    root_space: Space
    timings_ms: dict[str, float]
    # The refinement's evidence (``refine.py``): views behind each joint's final solve (0: ARN's joint as it
    # was, also everywhere when the refinement is off), and per joint type the 3D joints triangulated from the
    # frame's candidates (M, 3), for the continuity stage (``continuity.py``).
    support: np.ndarray = field(default_factory=lambda: np.zeros((0, NUM_JOINTS), np.int64))  # (P, J)
    joint_points: dict[int, np.ndarray] = field(default_factory=dict)
    # (P,) False for a pose the refinement found no support for (returned with ``keep_unsupported`` only, after
    # the supported ones): a tracker may let it continue a track, not start one.
    supported: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))


def root_volume(rig: Rig, pooled: Sequence[torch.Tensor], config: EstimatorConfig) -> tuple[torch.Tensor, torch.Tensor]:
    """Active voxels of the root volume: (coords (A, 3) int64, features (A, J)) from per-view pooled heatmaps."""
    # Pass 1, one channel: a voxel can only be active if its max-over-joints feature passes the threshold in
    # the mean and in enough single views (``Rig.root_min_hits``). Sampled only where enough views may have a
    # blob (``reach_counts``): on a court's 240,000 voxels and 8 views, a look-up each in place of a sample.
    grid = rig.root_grid
    maps = [p.amax(dim=0) for p in pooled]
    maybe = torch.nonzero(reach_counts(maps, rig.root_cells, config.threshold) >= rig.root_min_hits).squeeze(1)
    at = grid.select(maybe).grid
    per_view = torch.cat([bilinear(m[None], at[v]) for v, m in enumerate(maps)])  # (V, M), 0 where a view does not see
    # Counted in uint8 (a rig has far fewer than 256 views): summing the bools as int64 took twice as long.
    hits = (per_view >= config.threshold).view(torch.uint8).sum(0, dtype=torch.uint8)
    active = (hits >= rig.root_min_hits[maybe]) & (per_view.sum(0) >= rig.root_min_sum[maybe])
    candidates = maybe[active]  # (A0,)
    feats = backproject(
        pooled, grid.select(candidates), min_views=config.min_views, threshold=config.threshold
    )  # (A0, J)
    keep = feats.amax(dim=1) > 0
    linear = rig.root_index[candidates[keep]]
    X, Y, Z = rig.root_space.shape
    coords = torch.stack([linear // (Y * Z), (linear // Z) % Y, linear % Z], dim=-1)
    return coords, feats[keep]


def _with_unsupported(
    joints: np.ndarray,
    centers: torch.Tensor,
    scores: torch.Tensor,
    support: np.ndarray,
    weak: list[tuple[np.ndarray, torch.Tensor, torch.Tensor]],
    duplicate_mm: float,
) -> tuple[np.ndarray, torch.Tensor, torch.Tensor, np.ndarray, np.ndarray]:
    """The supported poses followed by the unsupported ones of both refinements that duplicate none of them nor
    each other (``refine.unsupported_apart``); their joints count as seen by no view."""
    w_joints = np.concatenate([w[0] for w in weak])
    w_scores = torch.cat([w[2] for w in weak])
    K = len(joints)
    all_joints = np.concatenate([joints, w_joints])
    kept = np.arange(len(all_joints)) < K
    apart = unsupported_apart(all_joints, np.concatenate([scores.numpy(), w_scores.numpy()]), kept, ~kept, duplicate_mm)
    take = apart[K:]
    return (
        np.concatenate([joints, w_joints[take]]),
        torch.cat([centers, torch.cat([w[1] for w in weak])[torch.from_numpy(take)]]),
        torch.cat([scores, w_scores[torch.from_numpy(take)]]),
        np.concatenate([support, np.zeros((int(take.sum()), NUM_JOINTS), support.dtype)]),
        np.arange(K + int(take.sum())) < K,
    )


def _halves_joined(
    joints: np.ndarray, support: np.ndarray, kept: np.ndarray, first_seed: int, seed_halves: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The second refinement's poses ``joints`` (P', J, 3) and ``support`` (P', J) with a bent-over person's two
    halves joined (``refine.join_halves``): the poses at a lone neck's seed and at its hip's seed
    (``Refined.seed_halves``), where ``kept`` (P,) kept both, the seeds' poses numbered from ``first_seed``.
    Returns the joints, the support and (P',) which of the poses remain."""
    at = np.cumsum(kept) - 1  # input pose -> its index among the kept
    pairs = {
        (int(at[first_seed + s]), int(at[first_seed + h]))
        for s, h in enumerate(seed_halves)
        if h >= 0 and kept[first_seed + s] and kept[first_seed + h]
    }
    if not pairs:
        return joints, support, np.ones(len(joints), bool)
    upper, lower = (np.array(side, int) for side in zip(*sorted(pairs), strict=True))
    joined, support, remain = join_halves(joints, support, upper, lower)
    return joined[remain], support[remain], remain


class PoseEstimator:
    """Runs the 3D stage with a JEN and an ARN on a rig; keeps no per-frame state."""

    def __init__(self, jen: JEN, arn: ARN, config: EstimatorConfig | None = None) -> None:
        self.jen = jen.eval()
        self.arn = arn.eval()
        self.config = config or EstimatorConfig()
        # The networks as run: in the compute dtype, and ARN channels-last, the layout its small 3D convolutions
        # (and the U-Net's upsampling) run about twice as fast in on CPU. Copies, so the caller's stay as given.
        self.dtype = compute_dtype(self.config.precision)
        self._jen = copy.deepcopy(self.jen).to(self.dtype)
        self._arn = copy.deepcopy(self.arn).to(self.dtype)
        self._arn.to(memory_format=torch.channels_last_3d)  # type: ignore[call-overload]  # documented, not typed

    def rig(self, cameras: Sequence[Camera], space: Space, heatmap_size: tuple[int, int]) -> Rig:
        """The per-rig set-up for heatmaps of ``heatmap_size`` (w, h)."""
        return make_rig(cameras, space, self.config, heatmap_size)

    @torch.inference_mode()
    def estimate(self, rig: Rig, heatmaps: torch.Tensor, *, views: Sequence[FrameDetections] | None = None) -> Estimate:
        """heatmaps (V, J, h, w) in [0, 1], root channel per ``apply_root_rule``; ``views``: the frame's 2D
        detections the heatmaps show, one per camera (image pixels), for the refinement (``refine.py``)."""
        cfg = self.config
        if heatmaps.shape[0] != len(rig.cameras) or heatmaps.shape[1] != NUM_JOINTS:
            raise ValueError(
                f"heatmaps of shape {tuple(heatmaps.shape)} for {len(rig.cameras)} cameras and {NUM_JOINTS} joints"
            )
        t = {"start": time.perf_counter()}

        def mark(name: str) -> None:
            t[name] = time.perf_counter()

        if (heatmaps.shape[-1], heatmaps.shape[-2]) != rig.heatmap_size:
            raise ValueError(f"heatmaps of size {tuple(heatmaps.shape[-2:])} for a rig set up for {rig.heatmap_size}")
        coords, feats = root_volume(rig, pool_views(heatmaps, rig.root_pool), cfg)
        mark("volume")
        shape = rig.root_space.shape
        if cfg.jen_mode == "sparse":
            out = self._jen.forward_sparse(feats.to(self.dtype), coords, shape).float()
            root_heat = torch.zeros(shape)
            root_heat[coords[:, 0], coords[:, 1], coords[:, 2]] = out[:, ROOT]
        else:
            dense = torch.zeros(NUM_JOINTS, *shape)
            dense[:, coords[:, 0], coords[:, 1], coords[:, 2]] = feats.T
            root_heat = self._jen.forward_dense(dense[None].to(self.dtype))[0, ROOT].float()
        mark("jen")
        # The sparse JEN's output is zero off the active set, so the maxima are found among those voxels alone.
        sites = coords if cfg.jen_mode == "sparse" else None
        kernel = max(3, 2 * int(cfg.peak_window_mm / cfg.root_voxel_mm / 2) + 1)
        index, scores = find_peaks(root_heat, replace(cfg.peaks, kernel=kernel), sites=sites)
        centers = rig.root_space.index_to_world(index.to(torch.float64)).float()  # (P, 3)
        mark("peaks")
        # The cubes' max-pooled heatmaps once per frame: ARN runs again at the refinement's seeds.
        cube_maps = pool_views(heatmaps, rig.cube_pool)
        joints = self.joints_at(rig, heatmaps, centers, cube_maps).numpy().astype(np.float64)
        mark("arn")
        support = np.zeros(joints.shape[:2], np.int64)
        joint_points: dict[int, np.ndarray] = {}
        weak: list[tuple[np.ndarray, torch.Tensor, torch.Tensor]] = []  # unsupported poses: joints, roots, scores
        if views is not None and cfg.refine.enabled:
            up = rig.root_space.R_world_space[:, 2]
            refined = refine(rig.cameras, joints, scores.numpy(), views, cfg.refine, up=up)
            weak.append((refined.weak_joints, centers[refined.weak], scores[refined.weak]))
            keep = torch.from_numpy(refined.keep)
            joints, centers, scores, support = refined.joints, centers[keep], scores[keep], refined.views
            if len(refined.seeds):
                # People JEN gave no root (two people under one peak): ARN at roots seeded from the detections,
                # then one refinement of everyone, so the new poses and the old share the detections fairly.
                seeds = torch.from_numpy(refined.seeds).float()
                at_seeds = self.joints_at(rig, heatmaps, seeds, cube_maps).numpy().astype(np.float64)
                # ARN's cube can centre on a neighbour the seed was not (the seed's person faint in the
                # heatmaps): that pose would duplicate the neighbour's, so the seed's triangulation starts instead.
                strayed = np.linalg.norm(at_seeds[:, ROOT] - refined.seeds, axis=-1) > cfg.refine.recover_gap_mm
                strayed &= np.isfinite(refined.seed_joints).all(axis=(1, 2))
                at_seeds[strayed] = refined.seed_joints[strayed]
                joints = np.concatenate([joints, at_seeds])
                centers = torch.cat([centers, seeds])
                scores = torch.cat([scores, torch.from_numpy(refined.seed_scores).to(scores.dtype)])
                again = refine(
                    rig.cameras,
                    joints,
                    scores.numpy(),
                    views,
                    replace(cfg.refine, recover_missed=False),
                    joint_points=refined.joint_points,
                )
                weak.append((again.weak_joints, centers[again.weak], scores[again.weak]))
                keep = torch.from_numpy(again.keep)
                joints, centers, scores, support = again.joints, centers[keep], scores[keep], again.views
                # A bent-over person seeded at the neck and at the hips: the two poses are its halves.
                joints, support, remain = _halves_joined(
                    joints, support, again.keep, len(refined.joints), refined.seed_halves
                )
                centers, scores = centers[torch.from_numpy(remain)], scores[torch.from_numpy(remain)]
            joint_points = {j: pts for j, (pts, _) in refined.joint_points.items() if j >= 0 and len(pts)}
            mark("refine")
        supported = np.ones(len(joints), bool)
        if cfg.keep_unsupported and any(len(w[0]) for w in weak):
            joints, centers, scores, support, supported = _with_unsupported(
                joints, centers, scores, support, weak, cfg.refine.duplicate_mm
            )

        names = list(t)
        timings = {n: (t[n] - t[p]) * 1000 for p, n in zip(names, names[1:], strict=False)}
        values, joint = feats.max(dim=1) if feats.shape[0] else (feats.new_zeros(0), coords.new_zeros(0))
        return Estimate(
            poses=Poses3D(joints=joints, scores=scores.numpy()),
            root_peaks=centers.numpy().astype(np.float64),
            root_scores=scores.numpy(),
            voxel_coords=coords.numpy(),
            voxel_values=values.numpy(),
            voxel_joint=joint.numpy(),
            root_space=rig.root_space,
            timings_ms=timings,
            support=support,
            joint_points=joint_points,
            supported=supported,
        )

    def heatmap_windows(self, rig: Rig, heatmaps: torch.Tensor, joints: torch.Tensor) -> torch.Tensor:
        """Step 2 without a network: per joint, the soft-argmax of ``window_beta`` times its own fine heatmap
        in windows of shrinking size around the current estimate; a window without signal leaves it as is."""
        cfg = self.config
        R = torch.as_tensor(rig.space.R_world_space, dtype=torch.float32)
        m = cfg.heatmap_window_voxels
        for size in cfg.heatmap_windows_mm:
            offsets = cube_offsets(size, m) @ R.T  # (M, 3) world
            fine = sample_windows(rig.cameras, heatmaps, joints[:, :, None, :] + offsets, cfg.min_views)
            fine = fine.reshape(*joints.shape[:2], m, m, m)
            step = index_to_offset(soft_argmax3d(cfg.window_beta * fine), size, m) @ R.T
            has_signal = fine.flatten(-3).amax(-1, keepdim=True) > cfg.threshold
            joints = torch.where(has_signal, joints + step, joints)
        return joints

    def joints_at(
        self, rig: Rig, heatmaps: torch.Tensor, centers: torch.Tensor, cube_maps: Sequence[torch.Tensor] | None = None
    ) -> torch.Tensor:
        """ARN for people rooted at ``centers`` (P, 3) world mm -> joints (P, J, 3) world mm. ``cube_maps``:
        ``pool_views(heatmaps, rig.cube_pool)``, when the caller has them."""
        if centers.shape[0] == 0:
            return torch.zeros(0, NUM_JOINTS, 3)
        cfg = self.config
        R = torch.as_tensor(rig.space.R_world_space, dtype=torch.float32)
        pooled = pool_views(heatmaps, rig.cube_pool) if cube_maps is None else cube_maps
        cubes = sample_cubes(
            rig.cameras, pooled, centers, rig.space, cfg.arn, min_views=cfg.min_views, threshold=cfg.threshold
        )
        # One cube alone runs about three times slower than two on CPU (24 against 7 ms a call on 2 cores: the
        # convolutions take another path for a batch of one), so a lone cube goes with a copy of itself.
        lone = cubes.shape[0] == 1
        logits, offsets = self._arn.coarse(
            (cubes.expand(2, *cubes.shape[1:]) if lone else cubes).to(self.dtype), sharpness=cfg.cube_sharpness
        )
        if lone:
            logits, offsets = logits[:1], offsets[:1]
        coarse = centers[:, None, :] + offsets @ R.T  # (P, J, 3)
        joints = coarse
        if cfg.window_mode == "heatmap":
            joints = self.heatmap_windows(rig, heatmaps, joints)
        else:
            # The window step follows its joint's own blob; repeating it from its own output lets an estimate
            # that step 1 left near a window's edge walk onto the blob (each pass moves at most half a window).
            for _ in range(cfg.window_passes):
                windows = window_inputs(
                    self._arn, rig.cameras, heatmaps, logits, centers, joints, rig.space, cfg.min_views
                )
                joints = joints + self._arn.fine(windows.to(self.dtype)) @ R.T
        # The root is the hips' midpoint (as in the Shelf/Campus protocol and our training skeletons); its input
        # channel is the hips' max, so ARN's own root estimate sits on a hip as often as between them.
        joints[:, ROOT] = 0.5 * (joints[:, J["l_hip"]] + joints[:, J["r_hip"]])
        return joints

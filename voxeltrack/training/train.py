"""Training the 3D networks on synthetic heatmaps made from camera parameters alone (the paper's section 6).

Every step draws a rig (a real one or a random one), a scene of 1-10 people with corrupted detections, and
trains both networks on it:

- JEN on the scene's root volume (exactly the volume ``estimate.py`` builds), MSE to Gaussian targets of every
  joint at the active voxels, weighted towards the joints so empty voxels do not drown them.
- ARN on cubes centred on each visible person's true root plus noise of the size JEN's peaks make, L1 on the
  joints of both steps (mm).

The paper trains JEN, then ARN; here ARN never sees JEN's output during training (its cubes are centred on
true roots), so the two are independent and share each scene, which halves the cost of making data.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from ..arn import ARN, ARNConfig, index_to_offset, soft_argmax3d
from ..camera import Camera
from ..cubes import sample_cubes, window_inputs
from ..estimate import (
    EstimatorConfig,
    Rig,
    apply_root_rule,
    make_rig,
    root_volume,
)
from ..heatmaps import heatmap_size_for
from ..jen import JEN, JENConfig, gaussian_targets
from ..skeleton import ROOT
from ..volume import Space, pool_views
from .synthetic import Corruption, floor_space, make_scene, random_rig, sample_poses


@dataclass(frozen=True)
class TrainConfig:
    steps: int = 3000
    # The paper trains at 1e-4 for 10 epochs of a large set; with a few thousand CPU steps 1e-4 had barely moved
    # ARN after 100 steps (415 mm mean error vs 320 mm at 1e-3), so: 1e-3, cosine-decayed to ``lr_final``.
    lr: float = 1e-3
    lr_final: float = 1e-4
    seed: int = 0
    max_people: int = 10
    real_rig_rate: float = 0.5  # share of steps on the real rigs given to ``train``, the rest on random rigs
    new_random_rig_every: int = 20  # steps
    root_noise_mm: float = 60.0  # std of the cube-centre error ARN is trained to tolerate
    window_noise_mm: float = 25.0
    jen_sigma_voxels: float = 0.75
    arn_people: int = 4  # people per scene that ARN trains on (0: ARN is not trained)
    # Train ARN's learned window step too. Off by default: the pipeline's default step 2 integrates the
    # heatmaps instead (``EstimatorConfig.window_mode``), and the window network costs about a fifth of a
    # step. The shipped window network was trained in the first 12,500 steps (docs/training.md).
    train_window: bool = False
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    jen: JENConfig = field(default_factory=JENConfig)
    arn: ARNConfig = field(default_factory=ARNConfig)


@dataclass
class TrainState:
    step: int
    jen_loss: float
    arn_coarse_mm: float
    arn_fine_mm: float
    seconds: float


def jen_loss(
    jen: JEN, rig: Rig, pooled: list[torch.Tensor], poses: np.ndarray, cfg: TrainConfig
) -> torch.Tensor | None:
    coords, feats = root_volume(rig, pooled, cfg.estimator)
    if coords.shape[0] == 0:
        return None
    out = jen.forward_sparse(feats, coords, rig.root_space.shape)  # (A, J)
    joints_index = torch.from_numpy(rig.root_space.world_to_index(poses)).float()  # (P, J, 3)
    target = gaussian_targets(joints_index, coords, sigma_voxels=cfg.jen_sigma_voxels)
    weight = 1 + 4 * target
    weight[:, ROOT] *= 3  # the root channel is the one the pipeline uses
    return ((out - target) ** 2 * weight).mean()


def arn_loss(
    arn: ARN,
    cameras: tuple[Camera, ...],
    space: Space,
    heatmaps: torch.Tensor,
    pooled: list[torch.Tensor],
    poses: np.ndarray,
    rng: np.random.Generator,
    cfg: TrainConfig,
) -> tuple[torch.Tensor, float, float] | None:
    if len(poses) == 0:
        return None
    gt = torch.from_numpy(poses).float()  # (P, J, 3)
    noise = torch.from_numpy(rng.normal(0, cfg.root_noise_mm, (len(poses), 3))).float()
    centers = gt[:, ROOT] + noise
    R = torch.as_tensor(space.R_world_space, dtype=torch.float32)
    c = cfg.arn
    est = cfg.estimator
    cubes = sample_cubes(cameras, pooled, centers, space, est.arn, min_views=est.min_views, threshold=est.threshold)
    logits, offsets = arn.coarse(cubes)
    coarse = centers[:, None] + offsets @ R.T
    l_coarse = (coarse - gt).norm(dim=-1)
    # L1 on the joints (the paper's loss, here in decimetres so it weighs like the terms below), plus a
    # cross-entropy of each softmax against a Gaussian around the true joint: dense supervision that gets the
    # heatmaps into shape in far fewer steps than the soft-argmax's gradient alone.
    loss = F.l1_loss(coarse, gt) / 100
    loss = loss + heatmap_ce(logits, (gt - centers[:, None]) @ R, c.cube_mm, c.cube_voxels, sigma_voxels=1.0)
    if not cfg.train_window:
        return loss, float(l_coarse.detach().mean()), float("nan")
    jitter = torch.from_numpy(rng.normal(0, cfg.window_noise_mm, coarse.shape)).float()
    window_centers = coarse.detach() + jitter
    windows = window_inputs(arn, cameras, heatmaps, logits, centers, window_centers, space, cfg.estimator.min_views)
    fine_logits = arn.window(windows.flatten(0, 1)).reshape(*windows.shape[:2], *windows.shape[-3:])
    fine = window_centers + index_to_offset(soft_argmax3d(fine_logits), c.window_mm, c.window_voxels) @ R.T
    l_fine = (fine - gt).norm(dim=-1)
    loss = loss + F.l1_loss(fine, gt) / 100
    loss = loss + heatmap_ce(fine_logits, (gt - window_centers) @ R, c.window_mm, c.window_voxels, sigma_voxels=1.0)
    return loss, float(l_coarse.detach().mean()), float(l_fine.detach().mean())


def heatmap_ce(
    logits: torch.Tensor, offsets: torch.Tensor, size_mm: float, voxels: int, *, sigma_voxels: float
) -> torch.Tensor:
    """Cross-entropy of softmax(logits) (P, J, n, n, n) against normalised Gaussians at ``offsets`` (P, J, 3)
    mm from the cube's centre (space frame)."""
    index = (offsets + size_mm / 2) / (size_mm / voxels) - 0.5  # (P, J, 3) continuous voxel indices
    r = torch.arange(voxels, dtype=torch.float32)
    gx, gy, gz = (torch.exp(-((r - index[..., k, None]) ** 2) / (2 * sigma_voxels**2)) for k in range(3))
    target = gx[..., :, None, None] * gy[..., None, :, None] * gz[..., None, None, :]  # (P, J, n, n, n)
    target = target / target.flatten(-3).sum(-1).clamp(min=1e-12)[..., None, None, None]
    log_prob = torch.log_softmax(logits.flatten(-3), dim=-1).reshape(logits.shape)
    return -(target * log_prob).flatten(-3).sum(-1).mean()


def train(
    real_rigs: dict[str, tuple[list[Camera], Space]],
    cfg: TrainConfig,
    *,
    jen: JEN | None = None,
    arn: ARN | None = None,
    progress: Callable[[TrainState], None] | None = None,
) -> tuple[JEN, ARN]:
    """Train (or fine-tune, when networks are given) on the given real rigs and random rigs."""
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    jen = jen or JEN(cfg.jen)
    arn = arn or ARN(cfg.arn)
    jen.train()
    arn.train()
    opt_jen = torch.optim.Adam(jen.parameters(), lr=cfg.lr)
    opt_arn = torch.optim.Adam(arn.parameters(), lr=cfg.lr)
    schedules = [
        torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=max(cfg.steps, 1), eta_min=cfg.lr_final)
        for opt in ((opt_jen, opt_arn) if cfg.arn_people > 0 else (opt_jen,))
    ]
    rig_cache: dict[str, Rig] = {}
    names = sorted(real_rigs)
    random_cams: list[Camera] = []
    random_space = floor_space()
    pose_bank = sample_poses(rng, 4096)
    start = time.perf_counter()
    ema = {"jen": 0.0, "c": 0.0, "f": 0.0}
    for step in range(cfg.steps):
        if names and rng.random() < cfg.real_rig_rate:
            name = names[int(rng.integers(len(names)))]
            cameras, space = real_rigs[name]
        else:
            if not random_cams or step % cfg.new_random_rig_every == 0:
                random_cams = random_rig(rng)
                rig_cache.pop("random", None)
            name, cameras, space = "random", random_cams, random_space
        if name not in rig_cache:
            size = heatmap_size_for(cameras[0].image_size)  # make_scene's shared heatmap size
            rig_cache[name] = make_rig(cameras, space, cfg.estimator, size)
        rig = rig_cache[name]
        if step % 512 == 0:
            pose_bank = sample_poses(rng, 4096)
        offset = int(rng.integers(0, len(pose_bank) - cfg.max_people))
        scene = make_scene(
            rng,
            cameras,
            space,
            num_people=int(rng.integers(1, cfg.max_people + 1)),
            corruption=Corruption.default(),
            poses=pose_bank[offset : offset + cfg.max_people],
        )
        heatmaps = apply_root_rule(scene.heatmaps)
        seen_by = (scene.visible[:, :, ROOT]).sum(0)  # (P,) views that see each root
        visible_poses = scene.poses[seen_by >= 2]
        if len(visible_poses) > cfg.arn_people:  # ARN's cost grows with people; a few per scene suffice
            visible_poses = visible_poses[rng.choice(len(visible_poses), cfg.arn_people, replace=False)]

        lj = jen_loss(jen, rig, pool_views(heatmaps, rig.root_pool), scene.poses, cfg)
        if lj is not None:
            opt_jen.zero_grad()
            lj.backward()
            opt_jen.step()
            ema["jen"] = 0.98 * ema["jen"] + 0.02 * float(lj.detach())
        la = arn_loss(
            arn, tuple(cameras), space, heatmaps, pool_views(heatmaps, rig.cube_pool), visible_poses, rng, cfg
        )
        if la is not None:
            opt_arn.zero_grad()
            la[0].backward()
            opt_arn.step()
            ema["c"] = 0.98 * ema["c"] + 0.02 * la[1]
            ema["f"] = 0.98 * ema["f"] + 0.02 * la[2]
        for schedule in schedules:
            schedule.step()
        if progress is not None:
            debias = 1 - 0.98 ** (step + 1)  # the averages start at 0
            progress(
                TrainState(
                    step + 1,
                    ema["jen"] / debias,
                    ema["c"] / debias,
                    ema["f"] / debias,
                    time.perf_counter() - start,
                )
            )
    return jen.eval(), arn.eval()


def save_weights(path: Path, jen: JEN, arn: ARN, cfg: TrainConfig, info: dict) -> None:
    """One file with both networks, their configs and how they were trained."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    torch.save(
        {
            "jen": jen.state_dict(),
            "arn": arn.state_dict(),
            "jen_config": asdict(cfg.jen),
            "arn_config": asdict(cfg.arn),
            "estimator_config": asdict(cfg.estimator),
            "train_config": {k: v for k, v in asdict(cfg).items() if k not in ("estimator", "jen", "arn")},
            "info": info,
        },
        tmp,
    )
    tmp.replace(path)

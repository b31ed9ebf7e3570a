"""ARN's inputs: each person's cube and each joint's windows, sampled from the views' heatmaps at their own points.

The cube (``ARNConfig.cube_mm`` wide, ``cube_voxels`` a side) is centred on a root and aligned with the space's
axes; a window (``window_mm``, ``window_voxels``) is centred on a joint's step-1 estimate. Points are world mm;
features are means over the views that see a point (``volume.backproject``), so the same code serves inference
(``estimate.py``) and training.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F

from .arn import ARN, ARNConfig, cube_offsets, resample_into_windows
from .camera import Camera
from .volume import Space, backproject, sampling_grid


def sample_cubes(
    cameras: Sequence[Camera],
    pooled: Sequence[torch.Tensor],
    centers: torch.Tensor,
    space: Space,
    config: ARNConfig,
    *,
    min_views: int,
    threshold: float,
) -> torch.Tensor:
    """ARN step-1 input: cubes (P, J, n, n, n) of features around ``centers`` (P, 3) world mm, back-projected
    from ``pooled`` (one (J, h, w) per view) as ``volume.backproject`` does with ``min_views`` and ``threshold``."""
    c = config
    n = c.cube_voxels
    # float32 is ample here: 1e-7 relative of a few metres is far below a pixel.
    offsets = cube_offsets(c.cube_mm, n)  # (n^3, 3) space frame
    R = torch.as_tensor(space.R_world_space, dtype=torch.float32)
    points = centers.float()[:, None, :] + offsets @ R.T  # (P, n^3, 3) world
    grid = sampling_grid(cameras, points.reshape(-1, 3))
    feats = backproject(pooled, grid, min_views=min_views, threshold=threshold)  # (P n^3, J)
    P = centers.shape[0]
    # A (P, J, n, n, n) view of (P, n, n, n, J) memory: channels-last, the layout ARN's convolutions run fastest
    # in on CPU (see ``estimate.PoseEstimator``), so no copy is made here.
    return feats.reshape(P, n, n, n, -1).permute(0, 4, 1, 2, 3)


def sample_windows(
    cameras: Sequence[Camera], heatmaps: torch.Tensor, points: torch.Tensor, min_views: int
) -> torch.Tensor:
    """Each joint's own channel at its window points: points (P, J, M, 3) world -> (P, J, M), mean over views."""
    P, Jn, M = points.shape[:3]
    flat = points.permute(1, 0, 2, 3).reshape(Jn, P * M, 3).float()  # joint-major
    grid = sampling_grid(cameras, flat.reshape(-1, 3))  # (V, J P M, 2)
    grids = grid.grid.reshape(len(cameras), Jn, 1, P * M, 2)
    total = torch.zeros(Jn, P * M)
    for v in range(len(cameras)):
        # Unseen points read 0 (see ``SamplingGrid``), so the sum over views needs no mask.
        total += F.grid_sample(heatmaps[v][:, None], grids[v], padding_mode="zeros", align_corners=False)[:, 0, 0]
    count = grid.seen.sum(0).reshape(Jn, P * M)
    mean = total / count.clamp(min=1) * (count >= min_views)
    return mean.reshape(Jn, P, M).permute(1, 0, 2)


def window_inputs(
    arn: ARN,
    cameras: Sequence[Camera],
    heatmaps: torch.Tensor,
    logits: torch.Tensor,
    centers: torch.Tensor,
    coarse_world: torch.Tensor,
    space: Space,
    min_views: int,
) -> torch.Tensor:
    """ARN step-2 input (P, J, 2, m, m, m): fine features and step-1 logits in windows at ``coarse_world``."""
    c = arn.config
    m = c.window_voxels
    R = torch.as_tensor(space.R_world_space, dtype=torch.float32)
    w_off = cube_offsets(c.window_mm, m)  # (M, 3) space frame
    points = coarse_world[:, :, None, :].float() + (w_off @ R.T)[None, None]  # (P, J, M, 3)
    fine = sample_windows(cameras, heatmaps, points, min_views)  # (P, J, M)
    # Window points in step-1 cube index coordinates, to resample its logits there.
    rel = (points - centers[:, None, None, :].float()) @ R  # space frame offsets from the cube centre
    cube_index = (rel + c.cube_mm / 2) / (c.cube_mm / c.cube_voxels) - 0.5
    prior = resample_into_windows(logits, cube_index)  # (P, J, M)
    P, Jn = fine.shape[:2]
    return torch.stack([fine, torch.sigmoid(prior)], dim=2).reshape(P, Jn, 2, m, m, m)

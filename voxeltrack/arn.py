"""Ambiguity Resolution Network (ARN): per-person cubes -> per-joint heatmaps -> joints by soft-argmax.

Coarse to fine, in two steps that both end in a soft-argmax (expectation, not argmax):

1. A 2 m cube around each root at 125 mm (16^3), features sampled from the coarse heatmaps, through a small
   3D U-Net to one heatmap per joint of *this* person (the network learns to suppress other people's joints).
2. Per joint, a 250 mm window at 31.25 mm (8^3) around the first estimate, holding that joint's own channel
   sampled from the full-resolution heatmaps plus the step-1 heatmap resampled into it, through three small
   convolutions. This is where the precision comes from; it costs little because each window is tiny.

Cubes and windows are axis-aligned with the capture space (``Space.R_world_space``); indices are ``[X, Y, Z]``
with voxel centres at ``(i + 0.5) * voxel - size / 2`` around the cube's centre.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from .skeleton import NUM_JOINTS


@dataclass(frozen=True)
class ARNConfig:
    cube_mm: float = 2000.0
    cube_voxels: int = 16
    window_mm: float = 250.0
    window_voxels: int = 8
    width: int = 16


def soft_argmax3d(logits: torch.Tensor) -> torch.Tensor:
    """Expected voxel index (..., 3) under softmax(logits) over the last three axes (..., X, Y, Z).

    A delta (one voxel at +inf relative to the rest) gives that voxel's index exactly.
    """
    X, Y, Z = logits.shape[-3:]
    prob = torch.softmax(logits.flatten(-3), dim=-1).reshape(logits.shape)
    ix = torch.arange(X, dtype=logits.dtype)
    iy = torch.arange(Y, dtype=logits.dtype)
    iz = torch.arange(Z, dtype=logits.dtype)
    ex = (prob.sum((-2, -1)) * ix).sum(-1)
    ey = (prob.sum((-3, -1)) * iy).sum(-1)
    ez = (prob.sum((-3, -2)) * iz).sum(-1)
    return torch.stack([ex, ey, ez], dim=-1)


def cube_offsets(size_mm: float, voxels: int, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """Voxel-centre offsets from a cube's centre, in the space frame (mm): (n^3, 3), ``[X, Y, Z]`` order."""
    step = size_mm / voxels
    r = (torch.arange(voxels, dtype=torch.float64) + 0.5) * step - size_mm / 2
    grid = torch.stack(torch.meshgrid(r, r, r, indexing="ij"), dim=-1)
    return grid.reshape(-1, 3).to(dtype)


def index_to_offset(index: torch.Tensor, size_mm: float, voxels: int) -> torch.Tensor:
    """Continuous cube indices (..., 3) -> offsets from the cube's centre, mm (space frame)."""
    return (index + 0.5) * (size_mm / voxels) - size_mm / 2


def _conv(cin: int, cout: int, k: int = 3, dilation: int = 1) -> nn.Conv3d:
    return nn.Conv3d(cin, cout, k, padding=dilation * (k // 2), dilation=dilation)


class CubeNet(nn.Module):
    """Step 1: (P, J, n, n, n) cube features -> (P, J, n, n, n) heatmap logits of the centred person.

    The logits start as ``prior_scale`` times the input itself (each joint's own channel already peaks at
    that joint when one person is in view), and the network learns what to add: mostly, to suppress the
    other people's joints. Training converges several times faster from there than from flat logits.
    """

    def __init__(self, width: int = 16, joints: int = NUM_JOINTS) -> None:
        super().__init__()
        self.prior_scale = nn.Parameter(torch.tensor(8.0))
        self.enc1 = nn.Sequential(_conv(joints, width), nn.ReLU(), _conv(width, width), nn.ReLU())
        self.enc2 = nn.Sequential(_conv(width, 2 * width), nn.ReLU(), _conv(2 * width, 2 * width), nn.ReLU())
        self.dec = nn.Sequential(_conv(3 * width, width), nn.ReLU(), nn.Conv3d(width, joints, 1))

    def forward(self, cubes: torch.Tensor) -> torch.Tensor:
        a = self.enc1(cubes)
        b = self.enc2(F.max_pool3d(a, 2))
        up = F.interpolate(b, scale_factor=2, mode="trilinear", align_corners=False)
        return self.dec(torch.cat([a, up], dim=1)) + self.prior_scale * cubes


class WindowNet(nn.Module):
    """Step 2: (B, 2, m, m, m) per-joint windows -> (B, m, m, m) logits, starting, like ``CubeNet``, from
    ``prior_scale`` times the joint's own fine heatmap (channel 0)."""

    def __init__(self, width: int = 8) -> None:
        super().__init__()
        self.prior_scale = nn.Parameter(torch.tensor(8.0))
        self.body = nn.Sequential(
            _conv(2, width), nn.ReLU(), _conv(width, width, dilation=2), nn.ReLU(), _conv(width, 1)
        )

    def forward(self, windows: torch.Tensor) -> torch.Tensor:
        return self.body(windows)[:, 0] + self.prior_scale * windows[:, 0]


class ARN(nn.Module):
    """Both steps; the geometry (sampling heatmaps at cube and window points) lives in ``estimate.py``."""

    def __init__(self, config: ARNConfig | None = None) -> None:
        super().__init__()
        self.config = config or ARNConfig()
        self.cube = CubeNet(self.config.width)
        self.window = WindowNet()

    def coarse(self, cubes: torch.Tensor, *, sharpness: float = 1.0) -> tuple[torch.Tensor, torch.Tensor]:
        """cubes (P, J, n, n, n) -> (logits (P, J, n, n, n), offsets (P, J, 3) mm from the cube centre): the
        soft-argmax of ``sharpness`` times the logits (training uses 1; see ``EstimatorConfig.cube_sharpness``)."""
        c = self.config
        logits = self.cube(cubes).float()  # the expectation in float32 whatever the network ran in
        return logits, index_to_offset(soft_argmax3d(sharpness * logits), c.cube_mm, c.cube_voxels)

    def fine(self, windows: torch.Tensor) -> torch.Tensor:
        """windows (P, J, 2, m, m, m) -> offsets (P, J, 3) mm from each window's centre."""
        c = self.config
        P, J = windows.shape[:2]
        logits = self.window(windows.flatten(0, 1)).float()  # the expectation in float32, as in ``coarse``
        logits = logits.reshape(P, J, *windows.shape[-3:])
        return index_to_offset(soft_argmax3d(logits), c.window_mm, c.window_voxels)


def resample_into_windows(logits: torch.Tensor, window_offsets_cube_index: torch.Tensor) -> torch.Tensor:
    """Trilinearly sample each joint's cube logits at window points.

    logits (P, J, n, n, n); window_offsets_cube_index (P, J, M, 3) continuous cube indices -> (P, J, M).
    """
    P, J, n = logits.shape[0], logits.shape[1], logits.shape[-1]
    # grid_sample's 5D grid is (x -> W, y -> H, z -> D); our volume is [X, Y, Z] = [D, H, W], so reverse.
    norm = (window_offsets_cube_index + 0.5) / n * 2 - 1
    grid = norm.flip(-1).reshape(P * J, 1, 1, -1, 3)
    out = F.grid_sample(
        logits.reshape(P * J, 1, n, n, n), grid, mode="bilinear", padding_mode="border", align_corners=False
    )
    return out.reshape(P, J, -1)

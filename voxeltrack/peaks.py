"""Root candidates: 3D non-maximum suppression on the root (mid-hip) heatmap."""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F


@dataclass(frozen=True)
class PeakConfig:
    threshold: float = 0.3  # minimum heatmap value of a root
    max_people: int = 10
    kernel: int = 3  # NMS window, voxels


def find_peaks(heatmap: torch.Tensor, config: PeakConfig | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Local maxima of a dense heatmap (X, Y, Z) above the threshold, best first, at most ``max_people``.

    Returns ``(index, score)``: index (K, 3) continuous voxel indices refined to sub-voxel precision by the
    centre of mass of the positive values in the 3x3x3 neighbourhood; score (K,) the peak value.
    """
    c = config or PeakConfig()
    h = heatmap[None, None]
    pooled = F.max_pool3d(h, c.kernel, stride=1, padding=c.kernel // 2)
    is_peak = (h == pooled) & (h >= c.threshold)
    linear = torch.nonzero(is_peak.flatten()).squeeze(1)
    if linear.numel() == 0:
        return heatmap.new_zeros((0, 3)), heatmap.new_zeros(0)
    scores, order = torch.sort(heatmap.flatten()[linear], descending=True, stable=True)
    X, Y, Z = heatmap.shape
    linear = linear[order]
    index = torch.stack([linear // (Y * Z), (linear // Z) % Y, linear % Z], dim=-1)  # (K, 3)
    # Plateaus make several equal maxima within one window: keep the first of them, greedily.
    keep: list[int] = []
    for i in range(index.shape[0]):
        if all(int((index[i] - index[k]).abs().max()) > c.kernel // 2 for k in keep):
            keep.append(i)
            if len(keep) == c.max_people:
                break
    index, scores = index[keep], scores[keep]
    return refine_peaks(heatmap, index), scores


def refine_peaks(heatmap: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """Sub-voxel peak positions (K, 3): centre of mass of max(value, 0) over each peak's 3x3x3 neighbourhood."""
    offsets = torch.stack(torch.meshgrid(*[torch.arange(-1, 2)] * 3, indexing="ij"), dim=-1).reshape(-1, 3)  # (27, 3)
    shape = torch.tensor(heatmap.shape)
    around = index[:, None, :] + offsets[None]  # (K, 27, 3)
    inside = ((around >= 0) & (around < shape)).all(-1)
    around = torch.minimum(around.clamp(min=0), shape - 1)
    values = heatmap[around[..., 0], around[..., 1], around[..., 2]].clamp(min=0) * inside  # (K, 27)
    weights = values / values.sum(-1, keepdim=True).clamp(min=1e-12)
    return (weights[..., None] * around.to(heatmap.dtype)).sum(1)

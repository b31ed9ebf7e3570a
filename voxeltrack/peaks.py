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


def find_peaks(
    heatmap: torch.Tensor, config: PeakConfig | None = None, sites: torch.Tensor | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """Local maxima of a dense heatmap (X, Y, Z) above the threshold, best first, at most ``max_people``.

    ``sites`` (A, 3) int, when given, are the only voxels that can be non-zero (the sparse JEN's active set):
    the maxima are then found among them alone, at a cost that does not grow with the volume of the space.

    Returns ``(index, score)``: index (K, 3) continuous voxel indices refined to sub-voxel precision by the
    centre of mass of the positive values in the 3x3x3 neighbourhood; score (K,) the peak value.
    """
    c = config or PeakConfig()
    X, Y, Z = heatmap.shape
    if sites is None:
        h = heatmap[None, None]
        pooled = F.max_pool3d(h, c.kernel, stride=1, padding=c.kernel // 2)
        is_peak = (h == pooled) & (h >= c.threshold)
        linear = torch.nonzero(is_peak.flatten()).squeeze(1)
    else:
        linear = _sparse_maxima(heatmap, sites, c)
    if linear.numel() == 0:
        return heatmap.new_zeros((0, 3)), heatmap.new_zeros(0)
    scores, order = torch.sort(heatmap.flatten()[linear], descending=True, stable=True)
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


def _sparse_maxima(heatmap: torch.Tensor, sites: torch.Tensor, c: PeakConfig) -> torch.Tensor:
    """Linear indices of the sites that are maxima of their NMS window, as the dense test finds them.

    A voxel above the threshold is a dense maximum unless a neighbour is strictly greater, and such a neighbour
    is above the threshold too: so only the sites above the threshold need comparing, with each other.
    """
    values = heatmap[sites[:, 0], sites[:, 1], sites[:, 2]]
    above = values >= c.threshold
    cand, vals = sites[above], values[above]
    is_peak = torch.ones(len(cand), dtype=torch.bool)
    for start in range(0, len(cand), 1024):  # chunks keep the pairwise table small
        near = (cand[start : start + 1024, None] - cand[None]).abs().amax(-1) <= c.kernel // 2
        is_peak[start : start + 1024] = ~(near & (vals[None] > vals[start : start + 1024, None])).any(1)
    Y, Z = heatmap.shape[1:]
    cand = cand[is_peak]
    return torch.sort(cand[:, 0] * (Y * Z) + cand[:, 1] * Z + cand[:, 2]).values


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

"""Joint Estimation Network (JEN): feature volume -> per-joint 3D heatmaps.

A stack of stride-1 3x3x3 convolutions, so the same weights run dense (``nn.functional.conv3d`` over the whole
volume) or sparse (submanifold convolution over the active voxels only, ``voxeltrack.sparse``). The two differ
only in what they compute at inactive voxels: the dense network lets responses spread into empty space and back,
the sparse one keeps every layer on the active set (the paper's SP Conv). Training mixes both executions so the
one set of weights serves both.

Heatmap targets are Gaussians of each joint's distance to the voxel centre (the paper's U*), max over people.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from .skeleton import NUM_JOINTS
from .sparse import SubMConv3d, neighbour_table


@dataclass(frozen=True)
class JENConfig:
    in_channels: int = NUM_JOINTS
    out_channels: int = NUM_JOINTS
    width: int = 32
    # Dilations of the 3x3x3 layers; their sum sets the receptive field (1 + 2 * sum voxels).
    dilations: tuple[int, ...] = (1, 1, 2, 2, 1)


class JEN(nn.Module):
    """JEN with weights in ``nn.Conv3d`` layout; ``forward_dense`` and ``forward_sparse`` share them."""

    def __init__(self, config: JENConfig | None = None) -> None:
        super().__init__()
        self.config = config or JENConfig()
        c = self.config
        chans = [c.in_channels] + [c.width] * len(c.dilations)
        self.layers = nn.ModuleList(
            SubMConv3d(chans[i], chans[i + 1], 3, dilation=d) for i, d in enumerate(c.dilations)
        )
        self.head = SubMConv3d(c.width, c.out_channels, 1)
        # Output = network + skip * input: each joint's channel already marks where that joint may be; the
        # network learns to sharpen it and remove ghosts (and, for the root, to move from the hips between them).
        self.skip = nn.Parameter(torch.tensor(0.5))

    def forward_dense(self, volume: torch.Tensor) -> torch.Tensor:
        """volume (B, C, X, Y, Z) -> heatmaps (B, J, X, Y, Z)."""
        x = volume
        for layer, d in zip(self._convs(), self.config.dilations, strict=True):
            x = F.relu(F.conv3d(x, layer.weight, layer.bias, padding=d, dilation=d))
        return F.conv3d(x, self.head.weight, self.head.bias) + self.skip * volume

    def forward_sparse(self, features: torch.Tensor, coords: torch.Tensor, shape: tuple[int, int, int]) -> torch.Tensor:
        """features (N, C) at active voxels ``coords`` (N, 3) of a volume of ``shape`` -> heatmaps (N, J)."""
        tables: dict[int, torch.Tensor] = {}
        x = features
        for layer, d in zip(self._convs(), self.config.dilations, strict=True):
            if d not in tables:
                tables[d] = neighbour_table(coords, shape, 3, d)
            x = F.relu(layer(x, tables[d]))
        head = self.head.weight.reshape(self.head.weight.shape[0], -1)  # 1x1x1 kernel: a matmul
        out = torch.addmm(self.head.bias, x, head.T) if self.head.bias is not None else x @ head.T
        return out + self.skip * features

    def _convs(self) -> list[SubMConv3d]:
        return [layer for layer in self.layers if isinstance(layer, SubMConv3d)]


def gaussian_targets(joints_index: torch.Tensor, coords: torch.Tensor, *, sigma_voxels: float) -> torch.Tensor:
    """Target heatmaps at voxels ``coords`` (N, 3) for joints (P, J, 3) given in continuous voxel indices.

    Returns (N, J): for each joint type the max over people of exp(-d^2 / (2 sigma^2)), d in voxels.
    """
    if joints_index.shape[0] == 0:
        return coords.new_zeros((coords.shape[0], joints_index.shape[1]), dtype=torch.float32)
    d2 = ((coords[:, None, None, :].float() - joints_index[None].float()) ** 2).sum(-1)  # (N, P, J)
    return torch.exp(-d2 / (2 * sigma_voxels**2)).amax(dim=1)

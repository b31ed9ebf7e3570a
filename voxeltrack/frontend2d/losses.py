"""Training losses of the 2D network (paper section 3.2-3.3).

- Heatmaps: L2 between predicted and target heatmaps (targets: Gaussians of sigma 2 at 1/4 resolution,
  ``heatmaps.render_keypoints``, the root channel by the project's rule, as for every input).
- Identity: FairMOT-style classification. The Re-ID map is sampled at each person's ground-truth pelvis, the
  L2-normalised, scaled feature goes through one fully connected layer to T classes (one per training
  instance: COCO has no identities, so every annotated person is its own class and augmentation supplies
  its different looks), and cross entropy over the classes is the loss.

Pixels here are the network input's (the image after augmentation), origin at the top-left pixel's centre.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn


def heatmap_loss(predicted: torch.Tensor, target: torch.Tensor, weight: torch.Tensor | None = None) -> torch.Tensor:
    """Mean squared error of (B, J, h, w) heatmaps; ``weight`` (B, J) masks joints out (0) or in (1)."""
    if predicted.shape != target.shape:
        raise ValueError(f"heatmaps {tuple(predicted.shape)} and targets {tuple(target.shape)} differ")
    squared = (predicted - target) ** 2  # (B, J, h, w)
    if weight is not None:
        squared = squared * weight[:, :, None, None]
    return squared.mean()


def sample_reid(reid: torch.Tensor, pixels: torch.Tensor, image_size: tuple[int, int]) -> torch.Tensor:
    """Re-ID maps (B, d, h, w) tiling the input image of ``image_size`` (W, H), sampled bilinearly at input
    pixels (B, N, 2) -> (B, N, d)."""
    W, H = image_size
    scale = torch.tensor([2.0 / W, 2.0 / H], dtype=reid.dtype, device=reid.device)
    grid = ((pixels.to(reid.dtype) + 0.5) * scale - 1.0)[:, :, None]  # (B, N, 1, 2), align_corners=False
    samples = F.grid_sample(reid, grid, mode="bilinear", padding_mode="border", align_corners=False)
    return samples[..., 0].transpose(1, 2)  # (B, N, d)


class IdentityClassifier(nn.Module):
    """FC + softmax over ``num_identities`` classes, on L2-normalised features scaled as FairMOT does
    (``sqrt(2) * log(T - 1)``, so the softmax can become confident whatever T is)."""

    def __init__(self, dim: int, num_identities: int) -> None:
        super().__init__()
        if num_identities < 1:
            raise ValueError(f"need at least one identity, got {num_identities}")
        self.fc = nn.Linear(dim, num_identities)
        self.scale = math.sqrt(2) * math.log(max(num_identities - 1, 2))

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        """(..., d) features -> (..., T) logits."""
        return self.fc(self.scale * F.normalize(features, dim=-1))


def identity_loss(
    reid: torch.Tensor,
    roots: torch.Tensor,
    identities: torch.Tensor,
    classifier: IdentityClassifier,
    *,
    image_size: tuple[int, int],
) -> torch.Tensor:
    """Cross entropy of the identity of every person, from the Re-ID map at their root.

    ``roots`` (B, N, 2) input pixels, ``identities`` (B, N) class indices with -1 for padding (no person).
    The paper's sum over people is taken as a mean so the loss does not grow with the crowd; 0 without people.
    """
    valid = identities >= 0  # (B, N)
    if not bool(valid.any()):
        return reid.sum() * 0.0  # keeps the graph (and DDP-style hooks) intact
    features = sample_reid(reid, roots, image_size)[valid]  # (M, d)
    return F.cross_entropy(classifier(features), identities[valid])

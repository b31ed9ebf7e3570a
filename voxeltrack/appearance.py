"""Re-ID features of 3D poses: sampled from each view's feature map at the pose's root, fused over views.

Following the paper (and FairMOT), a person's Re-ID feature in a view is the feature map's value at the
projection of the pelvis (``skeleton.ROOT``, the mid-hip); the person's feature is the average over views
weighted by each view's reliability (``occlusion.Occlusion.weights``), L2-normalised. The feature maps
themselves come from the 2D front end; this module only samples and fuses.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
import torch.nn.functional as F

from .camera import Camera, normalized_pixels, project_views

# A fused feature shorter than this (before normalisation) carries no direction worth comparing.
_MIN_NORM = 1e-8


def sample_features(
    feature_maps: torch.Tensor | None, cameras: Sequence[Camera], roots: np.ndarray
) -> np.ndarray | None:
    """Features (P, V, d) float32 of P people at their roots (P, 3) world mm, from maps (V, d, h, w).

    Each map tiles its camera's full image (any resolution; camera.py's ``normalized_pixels`` rule), sampled
    bilinearly (camera.py's ``project`` and ``normalized_pixels``, ``align_corners=False``). A root behind the
    camera or outside the image (``camera.visible``) gets zeros in that view. ``None`` maps (no
    appearance available) give ``None``.
    """
    if feature_maps is None:
        return None
    if feature_maps.ndim != 4 or feature_maps.shape[0] != len(cameras):
        shape = tuple(feature_maps.shape)
        raise ValueError(f"feature maps must be (V, d, h, w) with V = {len(cameras)} cameras, got {shape}")
    roots = np.asarray(roots, dtype=np.float64).reshape(-1, 3)
    P, V, d = roots.shape[0], len(cameras), feature_maps.shape[1]
    if P == 0:
        return np.zeros((0, V, d), dtype=np.float32)
    # camera.project's model in numpy for all views at once: torch's per-call overhead would make projection
    # alone cost more than the rest of tracking.
    pixels, depth, in_fov = project_views(cameras, roots)  # (V, P, 2), (V, P), (V, P)
    size = np.array([c.image_size for c in cameras], dtype=np.float64)[:, None]  # (V, 1, 2) (W, H)
    inside = np.all((pixels >= -0.5) & (pixels <= size - 0.5), axis=-1)
    seen = torch.from_numpy(in_fov & inside & (depth > 1.0))  # camera.visible's test
    pixels_t = torch.from_numpy(pixels)
    grid = torch.stack([normalized_pixels(c, pixels_t[v]) for v, c in enumerate(cameras)])  # (V, P, 2)
    grid = grid.to(feature_maps.dtype)[:, None]  # (V, 1, P, 2)
    with torch.no_grad():
        sampled = F.grid_sample(feature_maps, grid, mode="bilinear", padding_mode="zeros", align_corners=False)
    sampled = sampled[:, :, 0] * seen[:, None].to(sampled.dtype)  # (V, d, P)
    return sampled.permute(2, 0, 1).to(torch.float32).numpy().copy()  # (P, V, d)


def fuse(features: np.ndarray | None, weights: np.ndarray) -> np.ndarray | None:
    """Reliability-weighted average over views (P, V, d) x (P, V) -> (P, d), each row L2-normalised.

    A view whose feature is all zeros (the root was not visible there) counts as not seen whatever its weight.
    A person with no usable view gets a zero row (no appearance for that person); ``None`` when nobody has one
    (or no features were given).
    """
    if features is None:
        return None
    features = np.asarray(features, dtype=np.float32)
    weights = np.asarray(weights, dtype=np.float32)
    if features.ndim != 3 or weights.shape != features.shape[:2]:
        raise ValueError(f"features must be (P, V, d) and weights (P, V); got {features.shape} and {weights.shape}")
    if np.any(weights < 0):
        raise ValueError("reliability weights must be non-negative")
    seen = np.any(features != 0, axis=-1)  # (P, V)
    w = weights * seen
    fused = np.einsum("pv,pvd->pd", w, features)  # (P, d)
    norm = np.linalg.norm(fused, axis=-1, keepdims=True)
    usable = (w.sum(axis=1, keepdims=True) > 0) & (norm > _MIN_NORM)
    if features.shape[0] > 0 and not usable.any():
        return None
    return np.where(usable, fused / np.maximum(norm, _MIN_NORM), 0.0).astype(np.float32)

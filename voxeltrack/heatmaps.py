"""2D Gaussian heatmaps from keypoints, ungrouped candidates and projected synthetic poses.

Conventions (see ``camera``): heatmap pixel centres are integers, ``u_h = (u + 0.5) * w / W - 0.5`` maps
image pixels to heatmap pixels, and ``sigma`` is in heatmap pixels. A blob's amplitude is its score, so a
detection of score s gives a heatmap whose value at the blob's centre is s; overlapping blobs of one channel
are combined by their maximum (as OpenPose-style networks are trained), never summed.

Every blob is rendered only inside a window of ``3 * sigma`` around it, as an outer product of two 1D
Gaussians (``exp(-dx^2 / 2 sx^2) * exp(-dy^2 / 2 sy^2)``), and all blobs of all channels are merged in one
``scatter_reduce(amax)``: the cost grows with the number of blobs, not with channels x pixels.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch

from .camera import Camera, to_heatmap_pixels
from .io.detections import FrameDetections
from .skeleton import JOINTS

# Blobs are cut off at this many sigmas (exp(-4.5) = 1.1 % of the peak at the window's edge).
WINDOW_SIGMAS = 3.0


def heatmap_size_for(image_size: tuple[int, int]) -> tuple[int, int]:
    """The project's standard heatmap resolution, (w, h) = a quarter of the image (W, H), rounded up."""
    W, H = image_size
    return (math.ceil(W / 4), math.ceil(H / 4))


def _sigma_per_blob(sigma: float | torch.Tensor, n: int, *, what: str) -> torch.Tensor:
    """``sigma`` as a scalar, (n,) or (n, 2) (sigma_x, sigma_y) -> (n, 2) float32."""
    s = torch.as_tensor(sigma, dtype=torch.float32)
    if s.ndim == 0:
        s = s.expand(n, 2)
    elif s.shape == (n,):
        s = s[:, None].expand(n, 2)
    elif s.shape != (n, 2):
        raise ValueError(f"sigma must be a scalar, ({what},) or ({what}, 2); got shape {tuple(s.shape)}")
    if not bool(torch.all(s > 0)):
        raise ValueError("sigma must be positive")
    return s


def render_blobs(
    pixels_h: torch.Tensor,
    scores: torch.Tensor,
    channels: torch.Tensor,
    *,
    num_channels: int,
    heatmap_size: tuple[int, int],
    sigma: float | torch.Tensor = 2.0,
    ceiling: float | None = None,
) -> torch.Tensor:
    """Gaussian blobs at heatmap pixels ``pixels_h`` (N, 2) with amplitudes ``scores`` (N,) into the channels
    ``channels`` (N,) (int) of a (C, h, w) heatmap stack. ``sigma``: scalar, (N,) or (N, 2) heatmap pixels.
    ``ceiling``: no value above it (the stack clamped to it, at the cost of the blobs' cells, not the stack's).

    Blobs with score <= 0 or non-finite coordinates are skipped.
    """
    w, h = (int(heatmap_size[0]), int(heatmap_size[1]))
    pixels_h = torch.as_tensor(pixels_h, dtype=torch.float32).reshape(-1, 2)
    n = pixels_h.shape[0]
    scores = torch.as_tensor(scores, dtype=torch.float32).reshape(-1)
    channels = torch.as_tensor(channels, dtype=torch.int64).reshape(-1)
    if scores.shape[0] != n or channels.shape[0] != n:
        raise ValueError(f"{n} blob positions but {scores.shape[0]} scores and {channels.shape[0]} channels")
    if n and (int(channels.min()) < 0 or int(channels.max()) >= num_channels):
        raise ValueError(f"blob channels must lie in [0, {num_channels}); got {channels.min()}..{channels.max()}")
    if ceiling is not None and not ceiling > 0:
        raise ValueError(f"ceiling must be positive, got {ceiling}")
    sig = _sigma_per_blob(sigma, n, what="N")  # (N, 2)
    # empty + zero_ rather than zeros: about twice as fast for the ~15 MB of a 5-view stack here.
    out = torch.empty(num_channels * h * w, dtype=torch.float32).zero_()
    radius = int(math.ceil(WINDOW_SIGMAS * float(sig.max()))) if n else 0
    # Skip blobs that cannot touch the heatmap, so the integer casts below never see huge values.
    keep = (
        (scores > 0)
        & torch.isfinite(pixels_h).all(dim=1)
        & (pixels_h[:, 0] > -radius - 1)
        & (pixels_h[:, 0] < w + radius)
        & (pixels_h[:, 1] > -radius - 1)
        & (pixels_h[:, 1] < h + radius)
    )
    if not bool(keep.any()):
        return out.view(num_channels, h, w)
    pixels_h, scores, channels, sig = pixels_h[keep], scores[keep], channels[keep], sig[keep]
    offsets = torch.arange(-radius, radius + 1, dtype=torch.float32)  # (K,)
    centre = pixels_h.round()  # (M, 2) nearest pixel centre
    xs = centre[:, 0:1] + offsets  # (M, K)
    ys = centre[:, 1:2] + offsets  # (M, K)
    gx = torch.exp(-0.5 * ((xs - pixels_h[:, 0:1]) / sig[:, 0:1]) ** 2) * ((xs >= 0) & (xs < w))  # (M, K)
    gy = torch.exp(-0.5 * ((ys - pixels_h[:, 1:2]) / sig[:, 1:2]) ** 2) * ((ys >= 0) & (ys < h))  # (M, K)
    own = torch.ceil(WINDOW_SIGMAS * sig.amax(dim=1, keepdim=True))  # (M, 1): each blob's own window
    if bool((own < radius).any()):  # blobs of several widths: none reaches past its own window
        inside = offsets.abs() <= own  # (M, K)
        gx, gy = gx * inside, gy * inside
    values = scores[:, None, None] * gy[:, :, None] * gx[:, None, :]  # (M, K, K)
    if ceiling is not None:
        # Clamping commutes with the max that merges the blobs (both are monotone), and the zeros the stack
        # starts from lie below any ceiling > 0: the same stack as clamping it after.
        values.clamp_(max=ceiling)
    # Window cells outside the image have value 0 and land on an edge pixel, where amax(0, x) changes nothing.
    xi = xs.clamp(0, w - 1).to(torch.int64)
    yi = ys.clamp(0, h - 1).to(torch.int64)
    index = channels[:, None, None] * (h * w) + yi[:, :, None] * w + xi[:, None, :]  # (M, K, K)
    out.scatter_reduce_(0, index.reshape(-1), values.reshape(-1), reduce="amax", include_self=True)
    return out.view(num_channels, h, w)


def render_points(
    pixels_h: torch.Tensor,
    scores: torch.Tensor,
    *,
    heatmap_size: tuple[int, int],
    sigma: float | torch.Tensor = 2.0,
) -> torch.Tensor:
    """Batched rendering of many views: ``pixels_h`` (V, P, J, 2) in heatmap pixels, ``scores`` (V, P, J)
    -> heatmaps (V, J, h, w), people combined by max. ``sigma``: scalar, (V,) or (V, 2) (sigma_x, sigma_y)."""
    pixels_h = torch.as_tensor(pixels_h, dtype=torch.float32)
    scores = torch.as_tensor(scores, dtype=torch.float32)
    if pixels_h.ndim != 4 or pixels_h.shape[-1] != 2 or scores.shape != pixels_h.shape[:3]:
        raise ValueError(
            f"expected pixels (V, P, J, 2) and scores (V, P, J); got {tuple(pixels_h.shape)} and {tuple(scores.shape)}"
        )
    V, P, J = scores.shape
    sig = _sigma_per_blob(sigma, V, what="V")  # (V, 2)
    channels = (torch.arange(V)[:, None, None] * J + torch.arange(J)).expand(V, P, J)  # (V, P, J)
    heatmaps = render_blobs(
        pixels_h.reshape(-1, 2),
        scores.reshape(-1),
        channels.reshape(-1),
        num_channels=V * J,
        heatmap_size=heatmap_size,
        sigma=sig[:, None, None, :].expand(V, P, J, 2).reshape(-1, 2),
    )
    return heatmaps.view(V, J, heatmap_size[1], heatmap_size[0])


def render_keypoints(
    keypoints: np.ndarray | torch.Tensor,
    *,
    image_size: tuple[int, int],
    heatmap_size: tuple[int, int],
    sigma: float = 2.0,
) -> torch.Tensor:
    """Heatmaps (J, h, w) of grouped keypoints (P, J, 3) as (x, y, score), image pixels; score 0 = missing."""
    kp = torch.as_tensor(np.asarray(keypoints, dtype=np.float32) if isinstance(keypoints, np.ndarray) else keypoints)
    kp = kp.to(torch.float32)
    if kp.ndim != 3 or kp.shape[-1] != 3:
        raise ValueError(f"expected keypoints (P, J, 3) as (x, y, score); got shape {tuple(kp.shape)}")
    pixels_h = to_heatmap_pixels(kp[..., :2], image_size, heatmap_size)  # (P, J, 2)
    return render_points(pixels_h[None], kp[None, ..., 2], heatmap_size=heatmap_size, sigma=sigma)[0]


def render_candidates(
    candidates: Sequence[np.ndarray],
    *,
    image_size: tuple[int, int],
    heatmap_size: tuple[int, int],
    sigma: float = 2.0,
) -> torch.Tensor:
    """Heatmaps (J, h, w) of ungrouped peaks: per joint one (N_j, 3) array of (x, y, score), image pixels."""
    J = len(candidates)
    if J == 0:
        raise ValueError("candidates need one (N, 3) array per joint; got none")
    found, joint = _candidate_blobs(candidates)
    points, channels = torch.from_numpy(found), torch.from_numpy(joint)
    pixels_h = to_heatmap_pixels(points[:, :2], image_size, heatmap_size)  # (N, 2)
    return render_blobs(pixels_h, points[:, 2], channels, num_channels=J, heatmap_size=heatmap_size, sigma=sigma)


def _candidate_blobs(candidates: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Ungrouped peaks, per joint one (N_j, 3) array, as one list: points (N, 3) float32, their joints (N,)."""
    per_joint = [np.asarray(c, dtype=np.float32).reshape(-1, 3) for c in candidates]
    return np.concatenate(per_joint, axis=0), np.repeat(np.arange(len(per_joint)), [len(c) for c in per_joint])


# Blob width of rendered detections, in pixels of each view's own 1/4-resolution heatmap: what the 3D networks
# were trained on.
DETECTION_SIGMA = 2.0


def frame_heatmaps(
    cameras: Sequence[Camera], views: Sequence[FrameDetections | None], heatmap_size: tuple[int, int]
) -> torch.Tensor:
    """One frame's detections, one ``FrameDetections`` per camera (None: nothing detected), as heatmaps
    (V, 15, h, w) of the common ``heatmap_size`` (w, h): every candidate and every person's keypoint a Gaussian
    of amplitude = score, ``DETECTION_SIGMA`` wide in the view's own 1/4 pixels (along x), clamped to [0, 1].
    The root channel is left as rendered (``estimate.apply_root_rule`` is the caller's)."""
    if len(views) != len(cameras):
        raise ValueError(f"{len(views)} views of detections for {len(cameras)} cameras")
    w, h = heatmap_size
    Jn = len(JOINTS)
    # Every view's candidates and keypoints as one set of blobs into one (V J, h, w) stack: rendering each view,
    # and its people apart from its candidates, cost a zeroed stack, a maximum and a copy each.
    pixels, scores, channels, sigmas = [], [], [], []
    for v, (cam, fd) in enumerate(zip(cameras, views, strict=True)):
        if fd is None:
            continue
        found, found_joint = _candidate_blobs(fd.candidates)
        points, joint = [found], [found_joint]
        if len(fd.people):
            points.append(np.asarray(fd.people, dtype=np.float32).reshape(-1, 3))
            joint.append(np.tile(np.arange(Jn), len(fd.people)))
        # In numpy, the views' arrays made into tensors once: a few small torch calls per view cost more than the
        # arithmetic (the float32 results are the same, bit for bit).
        pts = np.concatenate(points, axis=0)
        pixels.append(to_heatmap_pixels(pts[:, :2], cam.image_size, heatmap_size))
        scores.append(pts[:, 2])
        channels.append(np.concatenate(joint) + v * Jn)
        sigmas.append(np.full(len(pts), DETECTION_SIGMA * w / max(1, round(cam.image_size[0] / 4)), np.float32))
    if not pixels:
        return torch.zeros(len(cameras), Jn, h, w)
    maps = render_blobs(
        torch.from_numpy(np.concatenate(pixels)),
        torch.from_numpy(np.concatenate(scores)),
        torch.from_numpy(np.concatenate(channels)),
        num_channels=len(cameras) * Jn,
        heatmap_size=heatmap_size,
        sigma=torch.from_numpy(np.concatenate(sigmas)),
        ceiling=1.0,  # a stack of blobs of positive scores is >= 0 already
    )
    return maps.view(len(cameras), Jn, h, w)

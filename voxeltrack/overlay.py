"""Projected 3D skeletons drawn over a view: the picture that shows whether estimates land on the people."""

from __future__ import annotations

import colorsys

import cv2
import numpy as np
import torch

from .camera import Camera, project, visible
from .skeleton import BONES


def id_bgr(track_id: int) -> tuple[int, int, int]:
    """A stable colour per identity (golden-angle hues), as BGR 0..255."""
    r, g, b = colorsys.hsv_to_rgb((track_id * 0.618033988749895 + 0.1) % 1.0, 0.85, 1.0)
    return int(255 * b), int(255 * g), int(255 * r)


def draw_skeletons(
    image: np.ndarray, camera: Camera, joints: np.ndarray, ids: np.ndarray, *, thickness: int | None = None
) -> np.ndarray:
    """A copy of ``image`` (H, W, 3) BGR with poses (P, 15, 3) world mm projected by ``camera`` drawn on it,
    each in its id's colour and labelled with the id. ``camera`` must match the image's size."""
    out = image.copy()
    H, W = out.shape[:2]
    t = thickness or max(1, round(min(H, W) / 250))
    for pose, pid in zip(np.asarray(joints).reshape(-1, 15, 3), np.asarray(ids).reshape(-1), strict=True):
        points = torch.tensor(np.asarray(pose, dtype=np.float64))  # a copy: tracks hold read-only arrays
        pixels, _ = project(camera, points)
        # Joints far outside the image (or past where the lens model is trusted) are not drawn.
        px, ok = pixels.numpy(), visible(camera, points, margin=0.25 * max(W, H)).numpy()
        colour = id_bgr(int(pid))
        for a, b in BONES:
            if ok[a] and ok[b]:
                cv2.line(out, tuple(int(v) for v in px[a]), tuple(int(v) for v in px[b]), colour, t, cv2.LINE_AA)
        for j in np.flatnonzero(ok):
            cv2.circle(out, tuple(int(v) for v in px[j]), t + 1, colour, -1, cv2.LINE_AA)
        if ok[0]:
            x, y = (int(v) for v in px[0])
            cv2.putText(out, str(int(pid)), (x + 4, y - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.5 + t / 4, colour, t)
    return out

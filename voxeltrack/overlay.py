"""Projected 3D skeletons drawn over a view: the picture that shows whether estimates land on the people.

A track's colour depends on its id alone (golden-angle hues, ``track_rgb``), so a person keeps its colour
across frames, pictures, the app's 3D scene and its web page (which gets the colours from the API).
"""

from __future__ import annotations

import colorsys

import cv2
import numpy as np
import torch

from .camera import Camera, project, visible
from .skeleton import BONES
from .tracks import NO_TRACK

NO_TRACK_RGB = (150, 150, 150)


def track_rgb(track_id: int) -> tuple[int, int, int]:
    """The colour (0..255 RGB) of a track; grey for a pose no track holds (``NO_TRACK``)."""
    if track_id == NO_TRACK:
        return NO_TRACK_RGB
    hue = (track_id * 0.618033988749895 + 0.1) % 1.0
    r, g, b = colorsys.hsv_to_rgb(hue, 0.7, 0.95)
    return (round(r * 255), round(g * 255), round(b * 255))


def track_rgbs(ids: np.ndarray) -> np.ndarray:
    """(P, 3) uint8 colours of ``ids`` (P,)."""
    return np.array([track_rgb(int(i)) for i in ids], dtype=np.uint8).reshape(-1, 3)


def track_hex(track_id: int) -> str:
    """``track_rgb`` as a CSS colour, ``#rrggbb``."""
    return "#{:02x}{:02x}{:02x}".format(*track_rgb(track_id))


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
        colour = track_rgb(int(pid))[::-1]  # OpenCV draws BGR
        for a, b in BONES:
            if ok[a] and ok[b]:
                cv2.line(out, tuple(int(v) for v in px[a]), tuple(int(v) for v in px[b]), colour, t, cv2.LINE_AA)
        for j in np.flatnonzero(ok):
            cv2.circle(out, tuple(int(v) for v in px[j]), t + 1, colour, -1, cv2.LINE_AA)
        if ok[0]:
            x, y = (int(v) for v in px[0])
            cv2.putText(out, str(int(pid)), (x + 4, y - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.5 + t / 4, colour, t)
    return out

"""The per-view occlusion overlay, and the selection's colour, shared by the 3D scene and the view strip.

Tracks keep the library's colours (``voxeltrack.overlay.track_rgb``; the web page gets them from the API).
The overlay paints each person's visible mask (``voxeltrack.occlusion.occlusion_masks``, rebuilt from the
stored boxes and depths, so it agrees with the stored weights) in its track's colour over the view.
"""

from __future__ import annotations

import cv2
import numpy as np

from voxeltrack.occlusion import Occlusion, occlusion_masks
from voxeltrack.overlay import track_rgbs

from .frame_view import FrameView

SELECTED_RGB = (255, 221, 0)
# Raster cells per image pixel of the masks (the occlusion stage's default).
MASK_SCALE = 1 / 8


def masks_of_view(view: FrameView, v: int, image_sizes: tuple[tuple[int, int], ...]) -> np.ndarray | None:
    """Visible masks (P, h, w) bool of the people of ``view`` in view ``v`` (people without a record row:
    empty); None when the run stored no occlusion. ``image_sizes`` (V,) of (W, H): the run's cameras."""
    record = view.record
    weights = record.occlusion_weights
    if weights is None or weights.shape[1] <= v:
        return None
    occ = Occlusion(
        weights=np.asarray(weights, dtype=np.float64),
        visible_fraction=np.asarray(weights, dtype=np.float64),
        boxes=np.asarray(record.occlusion_boxes, dtype=np.float64),
        depth=np.asarray(record.occlusion_depth, dtype=np.float64),
        image_sizes=tuple(image_sizes),
        scale=MASK_SCALE,
    )
    per_row = occlusion_masks(occ, v)  # (R, h, w)
    rows = view.rows
    keep = rows >= 0
    out = np.zeros((len(view), *per_row.shape[1:]), dtype=bool)
    out[keep] = per_row[rows[keep]]
    return out


def overlay_rgba(
    view: FrameView, v: int, image_sizes: tuple[tuple[int, int], ...], *, selected: int | None = None
) -> np.ndarray:
    """RGBA (h, w, 4) uint8 at mask resolution: each person's visible cells in its colour, see-through."""
    masks = masks_of_view(view, v, image_sizes)
    if masks is None:
        w, h = image_sizes[v]
        return np.zeros((max(1, round(h * MASK_SCALE)), max(1, round(w * MASK_SCALE)), 4), dtype=np.uint8)
    colors = track_rgbs(view.ids)  # (P, 3)
    if selected is not None:
        colors[view.ids == selected] = SELECTED_RGB
    # Visible masks of different people overlap only at depth ties; the first person's colour wins there.
    painted = masks.any(axis=0)  # (h, w)
    out = np.zeros((*painted.shape, 4), dtype=np.uint8)
    if len(view):
        out[..., :3] = colors[masks.argmax(axis=0)]
        out[..., 3] = np.where(painted, 110, 0)
    return out


def overlay_png(
    view: FrameView, v: int, image_sizes: tuple[tuple[int, int], ...], *, selected: int | None = None
) -> bytes:
    rgba = overlay_rgba(view, v, image_sizes, selected=selected)
    ok, data = cv2.imencode(".png", cv2.cvtColor(rgba, cv2.COLOR_RGBA2BGRA))
    assert ok
    return data.tobytes()


def blend(picture_rgb: np.ndarray | None, rgba: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """The overlay over a picture (RGB uint8, any size) at ``size`` (W, H); a dark background without one."""
    w, h = size
    base = np.full((h, w, 3), 24, np.uint8) if picture_rgb is None else cv2.resize(picture_rgb, (w, h))
    over = cv2.resize(rgba, (w, h), interpolation=cv2.INTER_NEAREST)
    painted = over[..., 3] > 0
    if painted.any():
        # One alpha for every painted cell (overlay_rgba uses one), so a weighted sum over the painted pixels.
        a = float(over[painted, 3].max()) / 255.0
        mixed = cv2.addWeighted(base, 1.0 - a, np.ascontiguousarray(over[..., :3]), a, 0.0)
        base[painted] = mixed[painted]
    return base

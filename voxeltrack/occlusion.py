"""How much each 3D pose is hidden by other people in each view: the reliability of its Re-ID feature there.

The paper's occlusion reasoning (section "Occlusion Relationship Reasoning"): a person's depth in a view is
the mean camera-frame depth of its joints; the person is a box parallel to the image plane at that depth,
tightly enclosing its projected joints. A minimum-depth map over everyone's boxes tells, for each location of
a box, whether someone nearer covers it; the fraction of the box that nobody nearer covers is the reliability
weight of the person's Re-ID feature in that view, and a box more than 70% covered gets weight 0.

The depth map is rasterised on a grid of cells ``scale`` times the image size (1/8 by default): a cell
belongs to a box when the cell's centre lies inside the box, and a box that contains no cell centre takes the
one cell its centre falls in, so tiny (far) people still count. A person whose joints are not all in front of
the camera, or whose box misses the image, is not in view: weight 0, fraction 0. Only boxes are stored
(``Occlusion``); the per-person masks are rebuilt on demand (``occlusion_masks``) by the same rasteriser,
so they match the weights.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from .camera import Camera, project_views
from .poses import Poses3D

# Joints nearer than this (mm, camera z) count as behind the camera: their projection is meaningless.
_NEAR_MM = 100.0
# Depth ties (mm) within this count as "not nearer": two people at the same depth do not hide each other.
_DEPTH_TOLERANCE_MM = 1.0


@dataclass(frozen=True)
class Occlusion:
    """Per-person, per-view occlusion of P poses in V views.

    ``weights`` (P, V): Re-ID reliability in [0, 1], the visible fraction, or 0 when more than
    ``max_occluded`` of the box is hidden or the person is not in view. ``visible_fraction`` (P, V): the
    box's fraction not hidden by nearer people (0 when not in view). ``boxes`` (P, V, 4): ``[u0, v0, u1,
    v1]`` full-image pixels (camera.py's pixel convention), clipped to the image; NaN when not in view.
    ``depth`` (P, V): mean camera-frame depth of the joints, mm (NaN when not in view).
    """

    weights: np.ndarray  # (P, V)
    visible_fraction: np.ndarray  # (P, V)
    boxes: np.ndarray  # (P, V, 4) px
    depth: np.ndarray  # (P, V) mm
    image_sizes: tuple[tuple[int, int], ...]  # (V,) of (W, H), the images the boxes belong to
    scale: float  # raster cells per image pixel used for the fractions

    def select(self, keep: np.ndarray) -> Occlusion:
        """The same occlusion for the poses ``keep`` (P,) bool only (the weights stay as computed with all)."""
        return replace(
            self,
            weights=self.weights[keep],
            visible_fraction=self.visible_fraction[keep],
            boxes=self.boxes[keep],
            depth=self.depth[keep],
        )

    @property
    def in_view(self) -> np.ndarray:
        """(P, V) bool: the pose is in front of the camera and its box overlaps the image."""
        return np.isfinite(self.depth)

    def to_json(self) -> dict:
        """A JSON-able dict (NaN -> None), for the stores and the viewer."""
        return {
            "weights": _nan_to_none(self.weights),
            "visible_fraction": _nan_to_none(self.visible_fraction),
            "boxes": _nan_to_none(self.boxes),
            "depth": _nan_to_none(self.depth),
            "image_sizes": [list(s) for s in self.image_sizes],
            "scale": self.scale,
        }


def _nan_to_none(array: np.ndarray, decimals: int = 3) -> list:
    """Nested lists of the array's values, rounded, with None for NaN and inf (strict JSON has neither)."""
    out = np.round(np.asarray(array, dtype=np.float64), decimals).astype(object)
    out[~np.isfinite(np.asarray(array, dtype=np.float64))] = None
    return out.tolist()


def pose_boxes(joints: np.ndarray, cameras: Sequence[Camera]) -> tuple[np.ndarray, np.ndarray]:
    """Boxes and depths of poses (P, J, 3) world mm in every view.

    Returns ``boxes`` (P, V, 4) ``[u0, v0, u1, v1]`` px clipped to the image and ``depth`` (P, V) mm, both NaN
    for a pose not in view (a joint behind the camera or outside the trusted field of view, or a box that
    misses the image).
    """
    P, J = joints.shape[:2]
    V = len(cameras)
    pixels, depth, in_fov = project_views(cameras, joints.reshape(-1, 3))
    pixels = pixels.reshape(V, P, J, 2)
    depth = depth.reshape(V, P, J)
    in_front = (in_fov.reshape(V, P, J) & (depth > _NEAR_MM)).all(axis=-1)  # (V, P)
    size = np.array([c.image_size for c in cameras], dtype=np.float64)[:, None]  # (V, 1, 2) (W, H)
    if J == 0:
        lo = hi = np.zeros((V, P, 2))
    else:
        lo, hi = pixels.min(axis=2), pixels.max(axis=2)  # (V, P, 2)
    # The image spans [-0.5, W - 0.5] x [-0.5, H - 0.5] (camera.py's pixel convention).
    boxes = np.concatenate([np.maximum(lo, -0.5), np.minimum(hi, size - 0.5)], axis=-1)  # (V, P, 4)
    on_image = (boxes[..., 0] <= boxes[..., 2]) & (boxes[..., 1] <= boxes[..., 3])
    ok = in_front & on_image & (J > 0)
    boxes[~ok] = np.nan
    mean_depth = np.where(ok, depth.mean(axis=-1) if J else 0.0, np.nan)  # (V, P)
    return boxes.transpose(1, 0, 2), mean_depth.T


def _raster_size(image_size: tuple[int, int], scale: float) -> tuple[int, int]:
    """(w, h) cells of the raster for an image of (W, H) pixels."""
    return max(1, int(round(image_size[0] * scale))), max(1, int(round(image_size[1] * scale)))


def _cell_ranges(boxes: np.ndarray, raster_size: np.ndarray, scale: float) -> np.ndarray:
    """Cell index ranges ``[i0, j0, i1, j1)`` (..., 4) int: the cells whose centres lie in each box (..., 4).

    Cell i spans pixels ``[i / s - 0.5, (i + 1) / s - 0.5)``, centre ``(i + 0.5) / s - 0.5``; a box that
    holds no cell centre gets the single cell its centre falls in. ``raster_size`` (..., 2) is (w, h) in
    cells, broadcast against the boxes. NaN boxes get empty ranges.
    """
    ok = np.isfinite(boxes).all(axis=-1)
    b = np.where(ok[..., None], boxes, 0.0)
    first = np.ceil((b[..., :2] + 0.5) * scale - 0.5)  # first cell centre at or after the box's start
    last = np.floor((b[..., 2:] + 0.5) * scale - 0.5)  # last cell centre at or before the box's end
    centre = np.floor(((b[..., :2] + b[..., 2:]) / 2 + 0.5) * scale)
    empty = last < first
    first = np.where(empty, centre, first)
    last = np.where(empty, centre, last)
    limit = np.asarray(raster_size) - 1
    first = np.clip(first, 0, limit)
    last = np.clip(last, 0, limit)
    ranges = np.concatenate([first, last + 1], axis=-1).astype(np.int64)
    ranges[~ok] = 0
    return ranges


def _visible_fractions(ranges: np.ndarray, depth: np.ndarray) -> np.ndarray:
    """Fraction (V, P) of each box's cells that nobody nearer covers, exactly as a minimum-depth raster gives.

    ``ranges`` (V, P, 4) cell ranges, ``depth`` (V, P) mm (NaN: not in view). Rather than rasterising, the box
    edges cut each view into at most (2P - 1)^2 rectangles that lie wholly inside or outside every box; the
    minimum-depth test runs on those rectangles, weighted by their cell counts.
    """
    xs = np.sort(np.concatenate([ranges[..., 0], ranges[..., 2]], axis=-1), axis=-1)  # (V, 2P)
    ys = np.sort(np.concatenate([ranges[..., 1], ranges[..., 3]], axis=-1), axis=-1)
    x0, x1 = xs[:, None, :-1], xs[:, None, 1:]  # (V, 1, 2P - 1)
    y0, y1 = ys[:, None, :-1], ys[:, None, 1:]
    in_u = (x0 >= ranges[..., 0:1]) & (x1 <= ranges[..., 2:3]) & (x1 > x0)  # (V, P, 2P - 1)
    in_v = (y0 >= ranges[..., 1:2]) & (y1 <= ranges[..., 3:4]) & (y1 > y0)
    inside = in_v[..., :, None] & in_u[..., None, :]  # (V, P, 2P - 1, 2P - 1)
    area = (y1 - y0)[..., :, None] * (x1 - x0)[..., None, :]  # (V, 1, 2P - 1, 2P - 1) cells
    d = np.where(np.isfinite(depth), depth, np.inf)[..., None, None]  # (V, P, 1, 1)
    person_depth = np.where(inside, d, np.inf)
    min_depth = person_depth.min(axis=1, keepdims=True)  # (V, 1, 2P - 1, 2P - 1)
    visible = inside & (person_depth <= min_depth + _DEPTH_TOLERANCE_MM)
    total = (inside * area).sum(axis=(-1, -2))  # (V, P)
    seen = (visible * area).sum(axis=(-1, -2))
    return np.where(total > 0, seen / np.maximum(total, 1), 0.0)


def occlusion(
    poses: Poses3D,
    cameras: Sequence[Camera],
    *,
    max_occluded: float = 0.7,
    scale: float = 1 / 8,
) -> Occlusion:
    """Occlusion of every pose in every view, and the Re-ID reliability weights that follow from it.

    ``max_occluded``: a box hidden by more than this fraction gets weight 0 (the paper's 70%).
    ``scale``: raster cells per image pixel of the minimum-depth map (the fractions count whole cells).
    """
    if not 0.0 <= max_occluded <= 1.0:
        raise ValueError(f"max_occluded must be in [0, 1], got {max_occluded}")
    if scale <= 0:
        raise ValueError(f"scale must be positive, got {scale}")
    P, V = len(poses), len(cameras)
    if P == 0 or V == 0:
        boxes, depth, fraction = np.full((P, V, 4), np.nan), np.full((P, V), np.nan), np.zeros((P, V))
    else:
        boxes, depth = pose_boxes(poses.joints, cameras)  # (P, V, 4), (P, V)
        raster = np.array([_raster_size(c.image_size, scale) for c in cameras])[:, None]  # (V, 1, 2)
        ranges = _cell_ranges(boxes.transpose(1, 0, 2), raster, scale)  # (V, P, 4)
        fraction = _visible_fractions(ranges, depth.T).T  # (P, V)
    weights = np.where(fraction >= 1.0 - max_occluded, fraction, 0.0)
    return Occlusion(
        weights=weights,
        visible_fraction=fraction,
        boxes=boxes,
        depth=depth,
        image_sizes=tuple(c.image_size for c in cameras),
        scale=float(scale),
    )


def occlusion_masks(
    occ: Occlusion, view: int, image_size: tuple[int, int] | None = None, scale: float | None = None
) -> np.ndarray:
    """Per-person visible masks (P, h, w) bool of one view: the cells of each box not hidden by nearer people.

    ``image_size`` (W, H) and ``scale`` default to those the occlusion was computed with; the masks then agree
    cell for cell with ``occ.visible_fraction``. The grid is ``round(W * scale) x round(H * scale)`` cells.
    """
    if not 0 <= view < occ.depth.shape[1]:
        raise ValueError(f"view {view} out of range: the occlusion has {occ.depth.shape[1]} views")
    size = occ.image_sizes[view] if image_size is None else (int(image_size[0]), int(image_size[1]))
    s = occ.scale if scale is None else float(scale)
    boxes = occ.boxes[:, view]  # (P, 4) px of the original image
    if size != occ.image_sizes[view]:
        # Carry the boxes to the requested image size by the pixel-centre rule of camera.py.
        sx = size[0] / occ.image_sizes[view][0]
        sy = size[1] / occ.image_sizes[view][1]
        boxes = (boxes + 0.5) * np.array([sx, sy, sx, sy]) - 0.5
    w, h = _raster_size(size, s)
    ranges = _cell_ranges(boxes, np.array([w, h]), s)  # (P, 4)
    cols, rows = np.arange(w), np.arange(h)
    in_u = (cols >= ranges[:, 0:1]) & (cols < ranges[:, 2:3])  # (P, w)
    in_v = (rows >= ranges[:, 1:2]) & (rows < ranges[:, 3:4])  # (P, h)
    inside = in_v[:, :, None] & in_u[:, None, :]  # (P, h, w)
    depth = occ.depth[:, view]
    d = np.where(np.isfinite(depth), depth, np.inf)[:, None, None]
    person_depth = np.where(inside, d, np.inf)
    min_depth = person_depth.min(axis=0, initial=np.inf)  # (h, w): the minimum-depth map
    return inside & (person_depth <= min_depth + _DEPTH_TOLERANCE_MM)

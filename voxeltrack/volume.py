"""Capture space, voxel grids and back-projection of 2D heatmaps into a feature volume.

Space frame: x and y span the floor, z points up, origin at the space's centre; it is tied to the world by
``R_world_space`` (identity for z-up worlds such as Shelf/Campus; a rotation for y-down worlds such as CMU
Panoptic's). Units are mm throughout.

Voxel (i, j, k) covers ``[lo + i * s, lo + (i + 1) * s)`` along each axis, with ``lo = -size / 2`` and
``s = size / shape``; its centre is ``lo + (i + 0.5) * s``. Volumes are indexed ``[..., X, Y, Z]``.

A voxel's feature is the mean of the heatmaps sampled at its projection over the views that see it; a voxel
seen by fewer than ``min_views`` views gets 0, because a single view says nothing about depth and would fill
the space with rays. A coarse grid is sampled from each view's heatmaps max-pooled by a factor of its own
(``pool_factors``, ``pool_views``), so that a joint's blob is as wide as the spacing of the voxel centres'
projections and no blob falls between them.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import torch
import torch.nn.functional as F

from .camera import Camera, grid_coordinates

# Features below this are set to zero: the paper's sparsity threshold.
ACTIVE_THRESHOLD = 0.15


@dataclass(frozen=True)
class Space:
    """A box of the world divided into voxels. ``center`` in world mm, ``size`` in mm along the space axes."""

    center: np.ndarray  # (3,) world, mm
    size: np.ndarray  # (3,) mm, along space x, y (floor) and z (up)
    shape: tuple[int, int, int]  # (X, Y, Z)
    R_world_space: np.ndarray = field(default_factory=lambda: np.eye(3))  # (3, 3) space axes -> world axes

    def __post_init__(self) -> None:
        object.__setattr__(self, "center", np.asarray(self.center, dtype=np.float64).reshape(3))
        object.__setattr__(self, "size", np.asarray(self.size, dtype=np.float64).reshape(3))
        object.__setattr__(self, "shape", tuple(int(s) for s in self.shape))
        object.__setattr__(self, "R_world_space", np.asarray(self.R_world_space, dtype=np.float64).reshape(3, 3))

    @property
    def voxel_size(self) -> np.ndarray:
        """(3,) mm."""
        return self.size / np.asarray(self.shape)

    @property
    def num_voxels(self) -> int:
        return int(np.prod(self.shape))

    @classmethod
    def with_voxel_size(cls, center, size, voxel_mm: float, *, R_world_space=None) -> Space:
        """A space whose shape is the size divided by ``voxel_mm`` (size rounded up to whole voxels)."""
        nx, ny, nz = (int(np.ceil(s / voxel_mm - 1e-9)) for s in np.asarray(size, dtype=np.float64))
        shape = (nx, ny, nz)
        rot = np.eye(3) if R_world_space is None else R_world_space
        return cls(center=center, size=np.asarray(shape) * voxel_mm, shape=shape, R_world_space=rot)

    def space_to_world(self, points_space: np.ndarray | torch.Tensor):
        """Points (..., 3) in the space frame (mm, origin at the centre) -> world mm."""
        if isinstance(points_space, torch.Tensor):
            R = torch.as_tensor(self.R_world_space, dtype=points_space.dtype)
            c = torch.as_tensor(self.center, dtype=points_space.dtype)
            return points_space @ R.T + c
        return points_space @ self.R_world_space.T + self.center

    def world_to_space(self, points_world: np.ndarray | torch.Tensor):
        """World points (..., 3) mm -> space frame (mm, origin at the centre)."""
        if isinstance(points_world, torch.Tensor):
            R = torch.as_tensor(self.R_world_space, dtype=points_world.dtype)
            c = torch.as_tensor(self.center, dtype=points_world.dtype)
            return (points_world - c) @ R
        return (points_world - self.center) @ self.R_world_space

    def index_to_world(self, index: np.ndarray | torch.Tensor):
        """Continuous voxel indices (..., 3) -> world mm; integer indices give voxel centres."""
        lo = -self.size / 2
        vs = self.voxel_size
        if isinstance(index, torch.Tensor):
            p = (index + 0.5) * torch.as_tensor(vs, dtype=index.dtype) + torch.as_tensor(lo, dtype=index.dtype)
        else:
            p = (index + 0.5) * vs + lo
        return self.space_to_world(p)

    def world_to_index(self, points_world: np.ndarray | torch.Tensor):
        """World mm (..., 3) -> continuous voxel indices (voxel centres are integers)."""
        p = self.world_to_space(points_world)
        lo = -self.size / 2
        vs = self.voxel_size
        if isinstance(p, torch.Tensor):
            return (p - torch.as_tensor(lo, dtype=p.dtype)) / torch.as_tensor(vs, dtype=p.dtype) - 0.5
        return (p - lo) / vs - 0.5

    def voxel_centers(self, dtype: torch.dtype = torch.float32) -> torch.Tensor:
        """World coordinates of all voxel centres, (X, Y, Z, 3)."""
        axes = [torch.arange(n, dtype=torch.float64) for n in self.shape]
        index = torch.stack(torch.meshgrid(*axes, indexing="ij"), dim=-1)
        return self.index_to_world(index).to(dtype)

    def contains(self, points_world: np.ndarray) -> np.ndarray:
        """Whether world points (..., 3) lie inside the space (bool, (...))."""
        p = self.world_to_space(np.asarray(points_world, dtype=np.float64))
        return np.all(np.abs(p) <= self.size / 2, axis=-1)


@dataclass(frozen=True)
class SamplingGrid:
    """Where a set of world points falls in each view, computed once per rig and point set.

    ``grid`` (V, N, 2) holds grid_sample coordinates (align_corners=False), ``seen`` (V, N) whether the point is
    in front of the camera and inside the image. Unseen points sit outside the image (``camera.UNSEEN``), so
    sampling a view with zero padding reads 0 there without a mask.
    """

    grid: torch.Tensor  # (V, N, 2)
    seen: torch.Tensor  # (V, N) bool

    @property
    def num_points(self) -> int:
        return int(self.grid.shape[1])

    def point_major(self) -> SamplingGrid:
        """The same grid stored point by point, (N, V, 2) and (N, V) seen as the (V, N, 2) and (V, N) views of
        them, so that ``select`` copies whole rows: a court's 27,000 of 240,000 voxels in 0.3 against 2.3 ms."""
        return SamplingGrid(
            grid=self.grid.permute(1, 0, 2).contiguous().permute(1, 0, 2), seen=self.seen.T.contiguous().T
        )

    def select(self, index: torch.Tensor) -> SamplingGrid:
        """The points ``index`` (M,) int64, as a grid stored view by view: ``grid_sample`` reads a point-major
        view's points a fifth slower (a court's back-projection 39 against 35 ms), more than the copy costs."""
        return SamplingGrid(
            grid=self.grid.permute(1, 0, 2).index_select(0, index).permute(1, 0, 2).contiguous(),
            seen=self.seen.T.index_select(0, index).T.contiguous(),
        )


def sampling_grid(cameras: Sequence[Camera], points_world: torch.Tensor) -> SamplingGrid:
    """Sampling locations of world points (N, 3) mm in every view."""
    points = points_world.reshape(-1, 3)
    if points.dtype != torch.float64:
        points = points.float()
    grid, seen = grid_coordinates(cameras, points)
    return SamplingGrid(grid=grid, seen=seen)


# A point's bilinear sample reaches a value only where one of the four pixels around it does. The cells below
# come from the sampling coordinates in float64, ``grid_sample`` takes them in float32: the two can put a point
# in neighbouring cells only within about 1e-4 px of a pixel centre, where the pixel between them weighs that
# little; the test takes this much off the threshold so that it never misses a point the sample reaches.
_CELL_SLACK = 1e-3


@dataclass(frozen=True)
class FootprintCells:
    """Where each point's bilinear footprint (its four pixels) lies in each view's map, once per rig.

    A view's cells are the footprint's possible top-left pixels in its (h, w) map padded by one zero pixel on every
    side, (h + 1) x (w + 1) of them, flattened; the views' cells follow each other in that order, then one cell
    that never holds a blob. ``cells`` (V, N) holds each point's cell in each view, that last one where the
    footprint lies wholly outside the map (unseen points among them).
    """

    cells: torch.Tensor  # (V, N) int64
    sizes: tuple[tuple[int, int], ...]  # (h, w) of each view's map


def footprint_cells(sampling: SamplingGrid, sizes: Sequence[tuple[int, int]]) -> FootprintCells:
    """The footprint cells of ``sampling``'s points in maps of ``sizes`` (h, w), one per view."""
    V, N = sampling.grid.shape[:2]
    if len(sizes) != V:
        raise ValueError(f"{len(sizes)} map sizes for a sampling grid of {V} views")
    outside = sum((h + 1) * (w + 1) for h, w in sizes)
    cells = torch.empty(V, N, dtype=torch.int64)
    first = 0
    for v, (h, w) in enumerate(sizes):
        g = sampling.grid[v].double()
        # grid_sample's pixel coordinate (align_corners=False), whose floor is the footprint's top-left.
        x0 = torch.floor(((g[:, 0] + 1) * w - 1) / 2)
        y0 = torch.floor(((g[:, 1] + 1) * h - 1) / 2)
        inside = (x0 >= -1) & (x0 <= w - 1) & (y0 >= -1) & (y0 <= h - 1)
        cells[v] = torch.where(inside, first + (y0 + 1) * (w + 1) + (x0 + 1), float(outside)).long()
        first += (h + 1) * (w + 1)
    return FootprintCells(cells=cells, sizes=tuple((int(h), int(w)) for h, w in sizes))


def reach_counts(maps: Sequence[torch.Tensor], cells: FootprintCells, threshold: float) -> torch.Tensor:
    """(N,) uint8: in how many views each point's bilinear sample of ``maps`` (one (h, w) per view, values >= 0)
    may reach ``threshold`` > 0. Never below the count of the samples that do: a point whose four pixels all lie
    below the threshold samples below it. A look-up in a table of the views' cells per point, not a sample."""
    blobs = []
    for v, m in enumerate(maps):
        if tuple(m.shape) != cells.sizes[v]:
            raise ValueError(f"view {v}'s map of size {tuple(m.shape)} for cells made for {cells.sizes[v]}")
        corners = F.max_pool2d(F.pad(m[None], (1, 1, 1, 1)), 2, stride=1)  # (1, h + 1, w + 1): each 2x2's max
        blobs.append(corners.flatten() >= threshold - _CELL_SLACK)
    table = torch.cat([*blobs, torch.zeros(1, dtype=torch.bool)]).view(torch.uint8)
    found = table.index_select(0, cells.cells.view(-1)).view(cells.cells.shape)  # (V, N)
    return found.sum(0, dtype=torch.uint8)


# Points a thread samples at least: below this (a room's few thousand) one batch, as splitting costs more.
_SPLIT_POINTS = 4096


def bilinear(maps: torch.Tensor, grid: torch.Tensor) -> torch.Tensor:
    """``grid_sample`` of maps (C, h, w) at grid (N, 2) (bilinear, zero padding, align_corners=False) -> (C, N).

    ``grid_sample`` spreads its batch over the threads, not a batch's points: many points are cut into one batch
    per thread (the maps expanded, not copied), each point's sample computed as it would be alone.
    """
    N = grid.shape[0]
    parts = min(torch.get_num_threads(), N // _SPLIT_POINTS)
    if parts <= 1:
        return F.grid_sample(maps[None], grid[None, None], mode="bilinear", padding_mode="zeros", align_corners=False)[
            0, :, 0
        ]
    size = -(-N // parts)
    padded = torch.cat([grid, grid.new_zeros(parts * size - N, 2)]).view(parts, 1, size, 2)
    sampled = F.grid_sample(
        maps[None].expand(parts, -1, -1, -1), padded, mode="bilinear", padding_mode="zeros", align_corners=False
    )  # (parts, C, 1, size)
    return sampled[:, :, 0].permute(1, 0, 2).reshape(maps.shape[0], parts * size)[:, :N]


def backproject(
    heatmaps: torch.Tensor | Sequence[torch.Tensor],
    sampling: SamplingGrid,
    *,
    min_views: int = 2,
    threshold: float = ACTIVE_THRESHOLD,
) -> torch.Tensor:
    """Mean over the views that see each point of the heatmap values at its projection.

    heatmaps (V, C, h, w) in [0, 1], or one (C, h_v, w_v) per view when their sizes differ -> features (N, C);
    values below ``threshold`` are zeroed.
    """
    V = len(heatmaps)
    if V == 0:
        raise ValueError("no views to back-project")
    if sampling.grid.shape[0] != V:
        raise ValueError(f"{V} heatmaps for a sampling grid of {sampling.grid.shape[0]} views")
    # Summed view by view into the first view's samples: stacking all (V, C, N) first and reducing them cost an
    # eighth more on a court's cubes (20 against 17 ms for 8 views). Unseen points read 0 (see ``SamplingGrid``).
    # Sampling only the points a view sees saved 2% on a court's active voxels (half of them unseen per view).
    total = torch.empty(0)
    for v, h in enumerate(heatmaps):
        sampled = bilinear(h, sampling.grid[v])
        total = sampled if v == 0 else total.add_(sampled)  # (C, N)
    count = sampling.seen.sum(0)  # (N,)
    features = total.div_(count.clamp(min=1)).mul_(count >= min_views)
    if threshold > 0:
        features.masked_fill_(features < threshold, 0.0)
    return features.T.contiguous()  # (N, C)


def pool_factors(
    cameras: Sequence[Camera], space: Space, heatmap_size: tuple[int, int], voxel_mm: float, max_pool: int
) -> tuple[int, ...]:
    """Per view, how many heatmap pixels a voxel of ``voxel_mm`` spans at the space's centre (>= 1).

    Max-pooling a view's heatmaps by that factor makes a joint's blob about as wide as the spacing of the voxel
    centres' projections, so bilinear sampling at the centres catches every blob whatever the camera's focal
    length, distance and resolution.
    """
    out = []
    for cam in cameras:
        focal_hm = float(cam.K[0, 0]) * heatmap_size[0] / cam.image_size[0]
        distance = float(np.linalg.norm(cam.center - space.center))
        out.append(int(np.clip(round(focal_hm * voxel_mm / max(distance, 1.0)), 1, max_pool)))
    return tuple(out)


def pool_views(heatmaps: torch.Tensor, factors: Sequence[int]) -> list[torch.Tensor]:
    """Each view's (J, h, w) heatmaps max-pooled by its factor (non-overlapping windows, ``ceil_mode``)."""
    return [max_pool(h, k) for h, k in zip(heatmaps, factors, strict=True)]


def max_pool(maps: torch.Tensor, k: int) -> torch.Tensor:
    """``F.max_pool2d(maps, k, k, ceil_mode=True)`` for maps (C, h, w), as strided views and reductions: two to
    four times faster on CPU. The partial last block is reduced apart, into the same output: no padded copy."""
    if k == 1:
        return maps
    C, h, w = maps.shape
    Hk, Wk = h // k, w // k
    # Rows first: a max over k whole rows is elementwise over contiguous memory (vectorised), and leaves the
    # slower reduction over k adjacent columns to an array k times smaller.
    rows = maps.new_empty(C, -(-h // k), w)
    torch.amax(maps[:, : Hk * k].unflatten(1, (Hk, k)), dim=2, out=rows[:, :Hk])
    if h % k:
        torch.amax(maps[:, Hk * k :], dim=1, keepdim=True, out=rows[:, Hk:])
    out = maps.new_empty(C, rows.shape[1], -(-w // k))
    torch.amax(rows[:, :, : Wk * k].unflatten(2, (Wk, k)), dim=3, out=out[:, :, :Wk])
    if w % k:
        torch.amax(rows[:, :, Wk * k :], dim=2, keepdim=True, out=out[:, :, Wk:])
    return out

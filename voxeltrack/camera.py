"""Pinhole cameras with OpenCV distortion, and projection of many points at once.

Conventions, written once for the whole project:

- World frame: the calibration's own world frame, in millimetres. Loaders scale cm or m to mm and never rotate;
  where the world's up axis is not +z the capture space carries the rotation (see ``volume.Space``).
- Camera frame: OpenCV's. x right, y down, z forward; ``points_cam = R @ points_world + t`` (t in mm).
  The camera centre in world coordinates is ``-R.T @ t``.
- Image pixels: origin at the centre of the top-left pixel, u to the right, v down (OpenCV's convention).
  An image of width W covers u in [-0.5, W - 0.5].
- Distortion: OpenCV's model with coefficients (k1, k2, p1, p2, k3).
- Heatmaps of size (h, w) for an image of size (H, W) tile the same area, so a pixel coordinate maps to
  heatmap coordinates by ``u_h = (u + 0.5) * w / W - 0.5``. Sampling heatmaps therefore uses
  ``grid_sample(..., align_corners=False)`` with ``x_norm = (u + 0.5) / W * 2 - 1``, which does not depend on the
  heatmap's resolution at all (``normalized_pixels``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import TypeVar

import cv2
import numpy as np
import torch

# Beyond this normalised radius (|x/z|, |y/z|) the distortion polynomial is not trusted: it can fold far-away
# points back into the image. Points past it are reported as not visible.
_MAX_NORMALISED_RADIUS = 2.5


@dataclass(frozen=True)
class Camera:
    """One calibrated camera. Units: pixels for ``K`` and ``image_size``, mm for ``t``.

    ``R`` (3, 3) and ``t`` (3,) map world to camera: ``points_cam = R @ X + t``.
    ``image_size`` is (W, H) of the full image the intrinsics belong to.
    """

    name: str
    K: np.ndarray  # (3, 3)
    R: np.ndarray  # (3, 3) world -> camera
    t: np.ndarray  # (3,) mm
    image_size: tuple[int, int]  # (W, H)
    dist: np.ndarray = field(default_factory=lambda: np.zeros(5))  # (5,) k1 k2 p1 p2 k3

    def __post_init__(self) -> None:
        object.__setattr__(self, "K", np.asarray(self.K, dtype=np.float64).reshape(3, 3))
        object.__setattr__(self, "R", np.asarray(self.R, dtype=np.float64).reshape(3, 3))
        object.__setattr__(self, "t", np.asarray(self.t, dtype=np.float64).reshape(3))
        dist = np.zeros(5)
        given = np.asarray(self.dist, dtype=np.float64).reshape(-1)[:5]
        dist[: given.size] = given
        object.__setattr__(self, "dist", dist)
        w, h = self.image_size
        object.__setattr__(self, "image_size", (int(w), int(h)))

    @property
    def center(self) -> np.ndarray:
        """Camera centre in world coordinates, mm. (3,)"""
        return -self.R.T @ self.t

    @property
    def optical_axis(self) -> np.ndarray:
        """Unit viewing direction in world coordinates. (3,)"""
        return self.R[2].copy()

    def scaled(self, new_size: tuple[int, int]) -> Camera:
        """The same camera for the image resized to ``new_size`` (W, H); keeps the pixel-centre convention."""
        sx = new_size[0] / self.image_size[0]
        sy = new_size[1] / self.image_size[1]
        K = self.K.copy()
        K[0, 0] *= sx
        K[0, 1] *= sx
        K[1, 1] *= sy
        # u' + 0.5 = (u + 0.5) * s  =>  cx' = (cx + 0.5) * s - 0.5
        K[0, 2] = (K[0, 2] + 0.5) * sx - 0.5
        K[1, 2] = (K[1, 2] + 0.5) * sy - 0.5
        return replace(self, K=K, image_size=(int(new_size[0]), int(new_size[1])))


@dataclass(frozen=True)
class StackedCameras:
    """V cameras' parameters stacked, for projecting many points in every view at once (``project_views``,
    ``project_rig``). Units and frames as ``Camera``'s."""

    R: np.ndarray  # (V, 3, 3) world -> camera
    t: np.ndarray  # (V, 3) mm
    K: np.ndarray  # (V, 3, 3)
    dist: np.ndarray  # (V, 5) k1 k2 p1 p2 k3
    image_size: np.ndarray  # (V, 2) W, H as float64

    @classmethod
    def of(cls, cameras: Sequence[Camera]) -> StackedCameras:
        return cls(
            R=np.stack([c.R for c in cameras]),
            t=np.stack([c.t for c in cameras]),
            K=np.stack([c.K for c in cameras]),
            dist=np.stack([c.dist for c in cameras]),
            image_size=np.array([c.image_size for c in cameras], dtype=np.float64),
        )

    def __len__(self) -> int:
        return len(self.R)


# numpy arrays or torch tensors: the lens model below is written once for both.
Array = TypeVar("Array", np.ndarray, torch.Tensor)


def distort(
    x: Array, y: Array, dist: Sequence, *, limit: float | Array = _MAX_NORMALISED_RADIUS
) -> tuple[Array, Array]:
    """OpenCV's lens distortion of normalised camera coordinates (x = X / Z, y = Y / Z), numpy or torch.

    ``dist`` is (k1, k2, p1, p2, k3), each a number or an array broadcasting against ``x`` (a (V, 1) column per
    view, say). Coordinates are clamped to ``limit`` first (see ``_MAX_NORMALISED_RADIUS``); a per-view limit
    broadcasts the same way, and an infinite one leaves a view unclamped.
    """
    # torch's stubs take a number or a tensor for the bounds, not the union; both work.
    x = x.clip(-limit, limit)  # type: ignore[arg-type]
    y = y.clip(-limit, limit)  # type: ignore[arg-type]
    k1, k2, p1, p2, k3 = dist
    r2 = x * x + y * y
    radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return xd, yd


def fold_radius(dist: np.ndarray) -> float:
    """Undistorted normalised radius at which ``r * radial(r)`` stops growing (inf when it never does within
    the trusted radius) for coefficients ``dist`` (5,).

    Barrel distortion (k1 < 0) eventually maps points far outside the field of view back into the image; where
    that must not count as seeing them (synthetic detections), test the radius against this.
    """
    k1, k2, _, _, k3 = dist
    r = np.linspace(0.0, _MAX_NORMALISED_RADIUS * np.sqrt(2), 2000)
    r2 = r * r
    slope = 1 + 3 * k1 * r2 + 5 * k2 * r2 * r2 + 7 * k3 * r2**3  # d/dr of r (1 + k1 r^2 + k2 r^4 + k3 r^6)
    bad = np.flatnonzero(slope <= 0.05)
    return float(r[bad[0]]) if bad.size else float("inf")


def project(camera: Camera, points_world: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Project world points (..., 3) in mm to pixels (..., 2).

    Returns ``(pixels, depth)``; depth is z in the camera frame, mm. Points with depth <= 0 get garbage pixels:
    check ``visible`` or the depth before using them.
    """
    dtype = points_world.dtype
    R = torch.as_tensor(camera.R, dtype=dtype)
    t = torch.as_tensor(camera.t, dtype=dtype)
    points_cam = points_world @ R.T + t  # (..., 3)
    depth = points_cam[..., 2]
    z = depth.clamp(min=1e-6)
    x = points_cam[..., 0] / z
    y = points_cam[..., 1] / z
    if camera.dist.any():
        x, y = distort(x, y, [float(c) for c in camera.dist])
    K = camera.K
    u = K[0, 0] * x + K[0, 1] * y + K[0, 2]
    v = K[1, 1] * y + K[1, 2]
    return torch.stack([u, v], dim=-1), depth


def _to_pixels(x: Array, y: Array, rig: StackedCameras, column: Callable[[np.ndarray], Array]) -> tuple[Array, Array]:
    """Normalised coordinates (V, N) of every view -> pixels u, v (V, N): the lens (for the views that have
    one, clamped to the trusted radius) then the intrinsics. ``column`` turns a per-view (V,) numpy array into
    a (V, 1) column of ``x``'s kind."""
    distorted = rig.dist.any(axis=1)  # (V,)
    # The polynomial costs as much as the rest together: skip it for rigs without distortion. Views without
    # distortion in a mixed rig get zero coefficients, the identity, and are not clamped.
    if distorted.any():
        limit = column(np.where(distorted, _MAX_NORMALISED_RADIUS, np.inf))
        x, y = distort(x, y, [column(rig.dist[:, i]) for i in range(5)], limit=limit)
    K = rig.K
    u = column(K[:, 0, 0]) * x + column(K[:, 0, 1]) * y + column(K[:, 0, 2])
    v = column(K[:, 1, 1]) * y + column(K[:, 1, 2])
    return u, v


def project_views(
    cameras: Sequence[Camera] | StackedCameras, points_world: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``project_rig`` in numpy: points (N, 3) world mm -> pixels (V, N, 2), depth (V, N) mm, and whether each
    point is in the trusted field of view (V, N) (``visible``'s test, less its depth and image-bounds checks).

    It exists because torch's per-operation overhead makes ``project`` about 0.1 ms per view for a handful of
    points, which alone would exceed the tracking stages' budget. Callers that project every frame through the
    same rig may pass its ``StackedCameras`` to skip restacking it.
    """
    rig = cameras if isinstance(cameras, StackedCameras) else StackedCameras.of(cameras)
    points_cam = points_world @ rig.R.transpose(0, 2, 1) + rig.t[:, None]  # (V, N, 3)
    depth = points_cam[..., 2]
    z = np.maximum(depth, 1e-6)
    x = points_cam[..., 0] / z
    y = points_cam[..., 1] / z
    in_fov = (np.abs(x) < _MAX_NORMALISED_RADIUS) & (np.abs(y) < _MAX_NORMALISED_RADIUS)
    u, v = _to_pixels(x, y, rig, lambda values: values[:, None])
    return np.stack([u, v], axis=-1), depth, in_fov


def visible(camera: Camera, points_world: torch.Tensor, *, margin: float = 0.0) -> torch.Tensor:
    """Whether each world point (..., 3) is in front of the camera and inside the image (bool, (...))."""
    shape = points_world.shape[:-1]
    _, _, seen = project_rig([camera], points_world.reshape(-1, 3), margin=margin)
    return seen[0].reshape(shape)


def project_rig(
    cameras: Sequence[Camera], points_world: torch.Tensor, *, margin: float = 0.0
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``project`` and ``visible`` for every camera at once: points (N, 3) world mm -> (pixels (V, N, 2),
    depth (V, N) mm, seen (V, N) bool). One batched computation instead of 2V calls."""
    dtype = points_world.dtype
    rig = StackedCameras.of(cameras)
    R = torch.as_tensor(rig.R, dtype=dtype)  # (V, 3, 3)
    t = torch.as_tensor(rig.t, dtype=dtype)  # (V, 3)
    # (V, 3, N): each coordinate a contiguous row, which keeps the elementwise work below vectorised. One
    # (3V, 3) x (3, N) product is ~15x faster on CPU than a batched matmul or einsum over views.
    V = len(cameras)
    cam = torch.addmm(t.reshape(3 * V, 1), R.reshape(3 * V, 3), points_world.T).view(V, 3, -1)
    x, y, depth = cam.unbind(1)
    z = depth.clamp(min=1e-6)
    x, y = x / z, y / z
    in_fov = (x.abs() < _MAX_NORMALISED_RADIUS) & (y.abs() < _MAX_NORMALISED_RADIUS)

    def column(values: np.ndarray) -> torch.Tensor:
        return torch.as_tensor(values, dtype=dtype)[:, None]  # (V, 1), broadcast over the points

    u, v = _to_pixels(x, y, rig, column)
    size = rig.image_size
    lo = -0.5 - margin
    inside = (u >= lo) & (v >= lo) & (u <= column(size[:, 0] - 0.5 + margin)) & (v <= column(size[:, 1] - 0.5 + margin))
    return torch.stack([u, v], dim=-1), depth, (depth > 1.0) & in_fov & inside


# Where ``grid_coordinates`` puts points a view does not see: outside [-1, 1] by more than a pixel, so that
# ``grid_sample`` with zero padding reads 0 there and callers need not mask the samples.
UNSEEN = -2.0


def grid_coordinates(cameras: Sequence[Camera], points_world: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``grid_sample`` coordinates (``normalized_pixels``) of points (N, 3) world mm in every view at once:
    (grid (V, N, 2) float32, seen (V, N) bool as ``project_rig``'s). Unseen points get ``UNSEEN``.

    Views without distortion (all of a synthetic rig's, most often) take a shorter path: the whole chain world
    -> pixel -> normalised coordinate is one (3, 4) matrix per view, so a point costs a matmul row, two divisions
    and the bounds tests, about 2.5x less than ``project_rig`` and the conversion.
    """
    V, N = len(cameras), points_world.shape[0]
    plain = [v for v, c in enumerate(cameras) if not c.dist.any()]
    distorted = [v for v, c in enumerate(cameras) if c.dist.any()]
    if not distorted:
        # UNSEEN already in place: copying the views' rows into a new grid and masking it again cost 40%.
        return _undistorted_grid(cameras, points_world)
    grid = torch.empty(V, N, 2, dtype=torch.float32)
    seen = torch.empty(V, N, dtype=torch.bool)
    if plain:
        grid[plain], seen[plain] = _undistorted_grid([cameras[v] for v in plain], points_world)
    cams = [cameras[v] for v in distorted]
    pixels, _, seen_d = project_rig(cams, points_world)
    size = torch.as_tensor([c.image_size for c in cams], dtype=pixels.dtype)[:, None]  # (V', 1, 2)
    normalised = ((pixels + 0.5) * (2.0 / size) - 1.0).to(torch.float32)
    grid[distorted] = normalised.masked_fill(~seen_d[..., None], UNSEEN)  # the plain rows have theirs
    seen[distorted] = seen_d
    return grid, seen


def _undistorted_grid(cameras: Sequence[Camera], points_world: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    rows = []
    for c in cameras:
        w, h = c.image_size
        # x_norm = (u + 0.5) * 2 / w - 1 with u = (K [R | t] X)_0 / z: fold that affine map into K's rows.
        to_norm = np.array([[2 / w, 0, (1 - w) / w], [0, 2 / h, (1 - h) / h], [0, 0, 1]])
        rows.append(to_norm @ c.K @ np.concatenate([c.R, c.t[:, None]], axis=1))
    P = torch.as_tensor(np.concatenate(rows), dtype=points_world.dtype)  # (3V, 4)
    hom = torch.addmm(P[:, 3:], P[:, :3], points_world.T).view(len(cameras), 3, -1)
    depth = hom[:, 2]
    inv = 1.0 / depth.clamp(min=1.0)
    gx, gy = hom[:, 0] * inv, hom[:, 1] * inv
    seen = (depth > 1.0) & (gx.abs() <= 1.0) & (gy.abs() <= 1.0)
    # Written straight into the (V, N, 2) grid with UNSEEN where not seen: a masked fill of the interleaved
    # grid through a broadcast mask was slower than the projection itself.
    grid = torch.empty(*seen.shape, 2, dtype=torch.float32)
    unseen = torch.tensor(UNSEEN, dtype=torch.float32)  # ``where`` with ``out`` takes no Python scalar
    torch.where(seen, gx.to(torch.float32), unseen, out=grid[..., 0])
    torch.where(seen, gy.to(torch.float32), unseen, out=grid[..., 1])
    return grid, seen


def triangulate(cameras: Sequence[Camera], pixels: np.ndarray, used: np.ndarray) -> np.ndarray:
    """Linear (DLT) triangulation: pixels (V, N, 2) of N points in each camera's image, ``used`` (V, N) bool
    -> world points (N, 3) mm; NaN where fewer than two views are used. Pixels are undistorted first."""
    V, N = used.shape
    if N == 0:
        return np.zeros((0, 3))
    rows = np.zeros((N, 2 * V, 4))
    for v, cam in enumerate(cameras):
        xy = cv2.undistortPoints(np.asarray(pixels[v], np.float64).reshape(-1, 1, 2), cam.K, cam.dist).reshape(N, 2)
        P = np.hstack([cam.R, cam.t[:, None]])  # normalised camera coordinates
        w = used[v].astype(np.float64)[:, None]
        rows[:, 2 * v] = w * (xy[:, :1] * P[2] - P[0])
        rows[:, 2 * v + 1] = w * (xy[:, 1:] * P[2] - P[1])
    X = np.linalg.svd(rows)[2][:, -1]  # (N, 4): the null vector of each point's rows
    with np.errstate(invalid="ignore", divide="ignore"):
        points = X[:, :3] / X[:, 3:]
    points[used.sum(0) < 2] = np.nan
    return points


def normalized_pixels(camera: Camera, pixels: torch.Tensor) -> torch.Tensor:
    """Pixels (..., 2) -> grid_sample coordinates in [-1, 1] for ``align_corners=False`` (see module doc)."""
    w, h = camera.image_size
    scale = torch.tensor([2.0 / w, 2.0 / h], dtype=pixels.dtype)
    return (pixels + 0.5) * scale - 1.0


def to_heatmap_pixels(pixels: torch.Tensor | np.ndarray, image_size: tuple[int, int], heatmap_size: tuple[int, int]):
    """Image pixels (..., 2) -> heatmap pixels for a heatmap of (w, h) tiling an image of (W, H)."""
    sx = heatmap_size[0] / image_size[0]
    sy = heatmap_size[1] / image_size[1]
    if isinstance(pixels, torch.Tensor):
        return torch.stack([(pixels[..., 0] + 0.5) * sx - 0.5, (pixels[..., 1] + 0.5) * sy - 0.5], dim=-1)
    return np.stack([(pixels[..., 0] + 0.5) * sx - 0.5, (pixels[..., 1] + 0.5) * sy - 0.5], axis=-1)


def look_at(
    name: str,
    center: np.ndarray,
    target: np.ndarray,
    *,
    focal: float,
    image_size: tuple[int, int],
    up: np.ndarray | None = None,
) -> Camera:
    """A distortion-free camera at ``center`` (mm) looking at ``target``; world up defaults to +z."""
    up = np.array([0.0, 0.0, 1.0]) if up is None else np.asarray(up, dtype=np.float64)
    center = np.asarray(center, dtype=np.float64)
    forward = np.asarray(target, dtype=np.float64) - center
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, up)
    if np.linalg.norm(right) < 1e-6:  # looking straight along up: any right vector will do
        right = np.cross(forward, np.array([1.0, 0.0, 0.0]))
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    R = np.stack([right, down, forward])  # rows: camera axes in world coordinates
    w, h = image_size
    K = np.array([[focal, 0.0, (w - 1) / 2], [0.0, focal, (h - 1) / 2], [0.0, 0.0, 1.0]])
    return Camera(name=name, K=K, R=R, t=-R @ center, image_size=(w, h))

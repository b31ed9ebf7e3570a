"""Camera rigs for synthetic scenes: the real rigs at hand (Shelf, Campus, a Panoptic subset) and random ones.

All rigs here live in z-up worlds, mm, with the floor at world z = 0, so that poses from ``bodies`` (z up,
feet on z = 0) can be dropped into them as they are. Panoptic's y-down cm world is turned z-up on load.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ...camera import Camera, StackedCameras, fold_radius, look_at, project_views
from ...volume import Space

IMAGE_SIZES: tuple[tuple[int, int], ...] = ((1920, 1080), (1280, 720), (1032, 776), (960, 540))
# VoxelPose JSON has no image size; these are the datasets' own.
REAL_IMAGE_SIZES = {"shelf": (1032, 776), "campus": (360, 288)}
PANOPTIC_DEMO_CAMERAS = ("00_03", "00_06", "00_12", "00_13", "00_23")
# Panoptic (y down) -> z up: X_zup = M^T X_pan, so x_cam = R_pan X_pan + t = (R_pan M) X_zup + t.
M_PANOPTIC = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
# Capture spaces of the real rigs (VoxelPose's configurations), world mm, z up.
REAL_SPACES = {
    "shelf": ((450.0, -320.0, 800.0), (8000.0, 8000.0, 2000.0)),
    "campus": ((3000.0, 4500.0, 1000.0), (12000.0, 12000.0, 2000.0)),
    "panoptic": ((0.0, -500.0, 800.0), (8000.0, 8000.0, 2000.0)),
}


def panoptic_to_z_up(camera: Camera) -> Camera:
    """A Panoptic camera (world y down, mm) re-expressed in the z-up world X_zup = M^T X_pan (mm)."""
    return replace(camera, R=camera.R @ M_PANOPTIC)


def real_rigs(shared_dir: str | Path) -> dict[str, list[Camera]]:
    """The Shelf, Campus and Panoptic-demo rigs from the shared data folder ``shared_dir`` (``../shared``).

    Rigs whose files are absent are left out. All are z-up, mm.
    """
    from ...io.calibration import load_calibration

    data = Path(shared_dir) / "data"
    rigs: dict[str, list[Camera]] = {}
    for name, size in REAL_IMAGE_SIZES.items():
        path = data / "calibrations" / f"calibration_{name}.json"
        if path.is_file():
            rigs[name] = [replace(c, image_size=size) for c in load_calibration(path).cameras]
    path = data / "panoptic_demo" / "camera_parameters.json"
    if path.is_file():
        cams = load_calibration(path, cameras=PANOPTIC_DEMO_CAMERAS).cameras
        rigs["panoptic"] = [panoptic_to_z_up(c) for c in cams]
    return rigs


def real_space(name: str, *, shape: tuple[int, int, int] = (80, 80, 20)) -> Space:
    """The capture space of a real rig (see ``REAL_SPACES``)."""
    if name not in REAL_SPACES:
        raise ValueError(f"no capture space for rig {name!r}; known: {', '.join(REAL_SPACES)}")
    center, size = REAL_SPACES[name]
    return Space(center=np.array(center), size=np.array(size), shape=shape)


def floor_space(
    size: Sequence[float] = (10000.0, 10000.0, 4000.0), *, shape: tuple[int, int, int] = (80, 80, 32)
) -> Space:
    """The space ``random_rig`` looks at: a box of ``size`` (mm) on the floor z = 0, centred on x = y = 0."""
    extent = np.asarray(size, dtype=np.float64)
    return Space(center=np.array([0.0, 0.0, extent[2] / 2]), size=extent, shape=shape)


def random_rig(
    rng: np.random.Generator,
    *,
    space_size: Sequence[float] = (10000.0, 10000.0, 4000.0),
    num_cameras: int | None = None,
) -> list[Camera]:
    """3-8 cameras on a ring or rectangle at or beyond the walls of ``floor_space(space_size)``, 1.5-5 m
    high, looking into it, with a field of view that roughly covers it and (half the time) mild distortion."""
    sx, sy = float(space_size[0]), float(space_size[1])
    n = int(num_cameras) if num_cameras is not None else int(rng.integers(3, 9))
    if n < 1:
        raise ValueError(f"a rig needs at least one camera, got num_cameras={n}")
    if rng.random() < 0.75:  # all around
        azimuth = rng.uniform(0, 2 * np.pi) + 2 * np.pi * np.arange(n) / n + rng.normal(0, 0.4 / n, n)
    else:  # from one side only, as Campus
        arc = rng.uniform(np.pi / 2, 1.5 * np.pi)
        azimuth = rng.uniform(0, 2 * np.pi) + arc * np.arange(n) / max(n - 1, 1) + rng.normal(0, 0.05, n)
    c, s = np.cos(azimuth), np.sin(azimuth)
    if rng.random() < 0.5:
        radius = rng.uniform(0.4, 0.75) * np.hypot(sx, sy) * rng.uniform(0.95, 1.05, n)
    else:
        a, b = sx / 2 * rng.uniform(0.95, 1.25), sy / 2 * rng.uniform(0.95, 1.25)
        radius = np.minimum(a / np.maximum(np.abs(c), 1e-9), b / np.maximum(np.abs(s), 1e-9))
    heights = np.clip(rng.uniform(1500, 5000) + rng.normal(0, 400, n), 1500, 5000)
    same_size = rng.random() < 0.8
    rig_size = IMAGE_SIZES[rng.integers(len(IMAGE_SIZES))]
    cameras = []
    for k in range(n):
        size = rig_size if same_size else IMAGE_SIZES[rng.integers(len(IMAGE_SIZES))]
        centre = np.array([radius[k] * c[k], radius[k] * s[k], heights[k]])
        target = np.array([rng.uniform(-0.25, 0.25) * sx, rng.uniform(-0.25, 0.25) * sy, rng.uniform(600, 1400)])
        cam = look_at(f"cam{k}", centre, target, focal=1.0, image_size=size)
        # Horizontal field of view 40-100 degrees (Campus 45, Shelf 52, Panoptic HD 61): a camera at the wall
        # sees a wedge of the space, as in real rigs; scenes place people where two or more cameras see them.
        W, H = size
        focal = W / 2 / np.tan(np.deg2rad(rng.uniform(40, 100)) / 2)
        K = np.array([[focal, 0.0, (W - 1) / 2], [0.0, focal, (H - 1) / 2], [0.0, 0.0, 1.0]])
        K[:2, 2] += rng.normal(0, 0.01, 2) * np.array([W, H])
        K[1, 1] *= rng.uniform(0.995, 1.005)
        dist = np.zeros(5)
        if rng.random() < 0.5:
            dist[:4] = [rng.uniform(-0.12, 0.03), rng.uniform(-0.02, 0.06), *rng.normal(0, 3e-4, 2)]
        cameras.append(replace(cam, K=K, dist=dist))
    return cameras


@dataclass(frozen=True)
class RigArrays:
    """A rig's cameras stacked for numpy projection of many points at once (where torch's per-camera
    ``camera.project`` would cost more than the work, e.g. trying placements): ``camera.project_views``, with
    the image bounds and, stricter than the pipeline, the fold of the distortion (``camera.fold_radius``)."""

    cameras: StackedCameras
    fold_radius: np.ndarray  # (V,) normalised radius beyond which the distortion folds back

    @classmethod
    def of(cls, cameras: Sequence[Camera]) -> RigArrays:
        return cls(cameras=StackedCameras.of(cameras), fold_radius=np.array([fold_radius(c.dist) for c in cameras]))

    @property
    def image_size(self) -> np.ndarray:
        """(V, 2) W, H."""
        return self.cameras.image_size

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """World points (N, 3) mm -> pixels (V, N, 2), depth (V, N) mm, in_view (V, N) bool."""
        pixels, depth, in_fov = project_views(self.cameras, points)
        points_cam = points @ self.cameras.R.transpose(0, 2, 1) + self.cameras.t[:, None]  # (V, N, 3)
        z = np.maximum(depth, 1e-6)
        r_undistorted = np.hypot(points_cam[..., 0] / z, points_cam[..., 1] / z)
        u, v = pixels[..., 0], pixels[..., 1]
        W, H = self.image_size[:, 0, None], self.image_size[:, 1, None]
        inside = (u >= -0.5) & (u <= W - 0.5) & (v >= -0.5) & (v <= H - 0.5)
        unfolded = r_undistorted < self.fold_radius[:, None]
        return pixels, depth, (depth > 1.0) & in_fov & unfolded & inside

"""What the 3D scene draws, as arrays: no viser here, so it can be checked and timed on its own.

Scene frame: the capture space's frame (x, y on the floor, z up; see ``volume.Space``) in metres, shifted so
that the floor (the bottom of the space) is z = 0. viser's cameras and frustums use OpenCV's axes, as
camera.py does, so a camera's orientation in the scene is ``R_space_world @ R_cam.T``.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import trimesh

from voxeltrack.camera import Camera
from voxeltrack.skeleton import BONES
from voxeltrack.volume import Space

from .frame_view import FrameView, top_voxels
from .overlays import SELECTED_RGB, track_rgbs

# How the scene reads at a glance: the skeletons are what one looks for, so they are drawn larger than the
# evidence around them. The voxels of a person surround its bones (their values peak at the joints), so they
# are drawn as small dots, a fraction of a voxel wide, that leave the bones in view between them; root peaks
# are translucent, as they sit on the hips.
JOINT_RADIUS_M = 0.05
BONE_THICKNESS_M = 0.04  # about a limb's width
VOXEL_POINT_SIZE = 0.3  # voxels: the width of a voxel's dot
PEAK_RADIUS_M = 0.1
PEAK_OPACITY = 0.35


@dataclass(frozen=True)
class SceneFrame:
    """How world mm maps into the scene."""

    space: Space

    def points(self, points_world: np.ndarray) -> np.ndarray:
        """World mm (..., 3) -> scene metres (..., 3) float32."""
        p = self.space.world_to_space(np.asarray(points_world, dtype=np.float64))
        p = p + np.array([0.0, 0.0, self.space.size[2] / 2])
        return (p / 1000.0).astype(np.float32)

    def camera_pose(self, camera: Camera) -> tuple[np.ndarray, np.ndarray]:
        """(wxyz (4,), position (3,)) of the camera in the scene, OpenCV axes."""
        R_scene_cam = self.space.R_world_space.T @ camera.R.T
        return _wxyz(R_scene_cam), self.points(camera.center)

    @property
    def floor_size(self) -> tuple[float, float]:
        return float(self.space.size[0] / 1000), float(self.space.size[1] / 1000)

    @property
    def center(self) -> np.ndarray:
        """The middle of the space, scene metres."""
        return np.array([0.0, 0.0, self.space.size[2] / 2000.0], dtype=np.float32)


def _wxyz(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of a rotation matrix (Shepperd's method, stable for every angle)."""
    m = R
    t = np.trace(m)
    if t > 0:
        s = np.sqrt(t + 1.0) * 2
        q = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        q = [(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s]
    elif m[1, 1] > m[2, 2]:
        s = np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        q = [(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s]
    else:
        s = np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        q = [(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s]
    wxyz = np.asarray(q, dtype=np.float64)
    return wxyz / np.linalg.norm(wxyz)


def frustum_shape(camera: Camera) -> tuple[float, float]:
    """(vertical fov in radians, aspect W / H) of a camera."""
    w, h = camera.image_size
    return 2.0 * float(np.arctan2(h / 2.0, camera.K[1, 1])), w / h


_SPHERE = trimesh.creation.icosphere(subdivisions=1, radius=1.0)
SPHERE_VERTICES = np.asarray(_SPHERE.vertices, dtype=np.float32)  # (n, 3) unit sphere
SPHERE_FACES = np.asarray(_SPHERE.faces, dtype=np.uint32)


@dataclass(frozen=True)
class Skeletons:
    """Joints as sphere instances (P * J of them, person-major: instance i is person i // J) and bones."""

    joint_positions: np.ndarray  # (P * J, 3) scene m
    joint_colors: np.ndarray  # (P * J, 3) uint8
    joint_scales: np.ndarray  # (P * J,)
    bones: np.ndarray  # (P * B, 2, 3) scene m
    bone_colors: np.ndarray  # (P * B, 2, 3) uint8
    label_positions: np.ndarray  # (P, 3) scene m, above the head
    labels: tuple[str, ...]
    ids: np.ndarray  # (P,) track id of each person


def skeletons(
    view: FrameView, frame: SceneFrame, *, selected: int | None, highlighted: tuple[int, ...] = ()
) -> Skeletons:
    """``highlighted``: tracks drawn in the selection's colour besides ``selected`` (a review flag's)."""
    P = len(view)
    J = view.joints.shape[1] if P else 15
    points = frame.points(view.joints)  # (P, J, 3)
    colors = track_rgbs(view.ids)  # (P, 3)
    is_selected = (view.ids == selected) if selected is not None else np.zeros(P, bool)
    is_selected = is_selected | np.isin(view.ids, np.asarray(highlighted, dtype=np.int64))
    colors[is_selected] = SELECTED_RGB
    joint_colors = np.repeat(colors, J, axis=0)
    scales = np.where(np.repeat(is_selected, J), 1.5, 1.0) * JOINT_RADIUS_M
    a = np.array([b[0] for b in BONES])
    b = np.array([b[1] for b in BONES])
    bones = np.stack([points[:, a], points[:, b]], axis=2).reshape(-1, 2, 3)  # (P * B, 2, 3)
    bone_colors = np.repeat(np.repeat(colors[:, None, None, :], len(BONES), axis=1), 2, axis=2).reshape(-1, 2, 3)
    top = points.max(axis=1) if P else np.zeros((0, 3), np.float32)
    heads = points.mean(axis=1) if P else np.zeros((0, 3), np.float32)
    heads[:, 2] = top[:, 2] + 0.18 if P else 0
    labels = tuple(
        ("untracked" if i < 0 else f"#{int(i)}") + ("  (selected)" if s else "")
        for i, s in zip(view.ids, is_selected, strict=True)
    )
    return Skeletons(
        joint_positions=points.reshape(-1, 3),
        joint_colors=joint_colors.astype(np.uint8),
        joint_scales=scales.astype(np.float32),
        bones=bones.astype(np.float32),
        bone_colors=bone_colors.astype(np.uint8),
        label_positions=heads.astype(np.float32),
        labels=labels,
        ids=view.ids.copy(),
    )


# Value -> colour: OpenCV's turbo map, low values blue, high red.
_TURBO = cv2.applyColorMap(np.arange(256, dtype=np.uint8)[:, None], cv2.COLORMAP_TURBO)[:, 0, ::-1].copy()
# The same map indexed by the bits of a float16 voxel value (0.15 .. 1 -> blue .. red), and float16 voxel
# coordinates indexed by integer voxel index: gathers, which are several times faster than numpy's float16
# conversions, on the path that runs at every frame switch.
_all_f16 = np.arange(1 << 16, dtype=np.uint32).astype(np.uint16).view(np.float16).astype(np.float32)
with np.errstate(invalid="ignore"):  # the NaN bit patterns
    _F16_RGB = _TURBO[np.nan_to_num(np.clip((_all_f16 - 0.15) * (255.0 / 0.85), 0, 255)).astype(np.uint8)]
_INDEX_F16 = np.arange(2048, dtype=np.float16)  # float16 holds every integer up to 2048 exactly
del _all_f16


@dataclass(frozen=True)
class VoxelCloud:
    """Voxels as a point cloud in voxel units: scene position = ``points * scale + offset`` (the cloud node's
    scale and position), so the points are the voxel indices themselves. (N, 3) float16, colours (N, 3)."""

    points: np.ndarray  # (N, 3) float16 voxel indices
    colors: np.ndarray  # (N, 3) uint8
    scale: tuple[float, float, float]  # m per voxel
    offset: tuple[float, float, float]  # scene m of voxel (0, 0, 0)'s centre


def voxel_cloud(
    view: FrameView, frame: SceneFrame, *, joint: int | None, limit: int, min_value: float = 0.0
) -> VoxelCloud:
    """Active voxels coloured by value; ``joint``: only those whose strongest joint is this one (None: all,
    coloured by their maximum); only values of at least ``min_value``. At most ``limit``, the highest first."""
    record = view.record
    index, values = record.voxel_index, record.voxel_value
    if values.shape[0] > limit:
        pick = top_voxels(record, limit)
        index, values, joints = index[pick], values[pick], record.voxel_joint[pick]
    else:
        joints = record.voxel_joint
    keep = None
    if joint is not None:
        keep = joints == joint
    if min_value > 0:
        high = values >= min_value
        keep = high if keep is None else keep & high
    if keep is not None:
        index, values = index[keep], values[keep]
    space = frame.space
    vs = space.voxel_size / 1000.0
    offset = (0.5 * space.voxel_size - space.size / 2 + np.array([0.0, 0.0, space.size[2] / 2])) / 1000.0
    fits = index.size == 0 or (int(index.max()) < _INDEX_F16.shape[0] and int(index.min()) >= 0)
    points = np.take(_INDEX_F16, index) if fits else index.astype(np.float16)
    colors = np.take(_F16_RGB, np.ascontiguousarray(values, dtype=np.float16).view(np.uint16), axis=0)
    return VoxelCloud(
        points=points,
        colors=colors,
        scale=(float(vs[0]), float(vs[1]), float(vs[2])),
        offset=(float(offset[0]), float(offset[1]), float(offset[2])),
    )


def peak_colors(scores: np.ndarray) -> np.ndarray:
    """Root peaks coloured by score (N, 3) uint8, same map as the voxels."""
    level = np.clip(np.asarray(scores, dtype=np.float32), 0.0, 1.0)
    return _TURBO[(level * 255).astype(np.uint8)]

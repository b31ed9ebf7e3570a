"""What a rig of cameras can see: the capture space it covers, and signs that its calibration is wrong.

``fit_space`` picks the capture space from the cameras alone (a session without one in session.json uses it);
``check_rig`` turns common calibration mistakes (wrong units, a camera turned away, a wrong up axis) and
detections outside the image into warnings a person can act on; after a run, ``outside_the_space`` says where
someone seems to stand beyond the space's walls.

Frames: world mm (the calibration's), and the space frame of ``volume.Space`` (x, y on the floor, z up).
The floor is assumed at height 0 along the up axis, as in Shelf, Campus, CMU Panoptic and Qualisys rigs,
unless a camera hangs too low for that to hold.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence

import numpy as np
import torch

from .camera import Camera, visible
from .io.calibration import guess_up_axis, up_vector
from .volume import Space

VOXEL_MM = 62.5  # the paper's fine voxel: 8 voxels per 0.5 m
_ROUND_MM = 500.0  # floor extents are rounded outwards to this
_PAD_MM = 500.0  # margin around the area seen by enough cameras, so people at its edge fit whole
_FLOOR_BELOW_MM = 125.0  # feet sit on the floor; the space starts a little below it
_HEIGHT_MM = 2500.0  # floor to ceiling of the space: a standing person with raised hands
_PROBE_HEIGHTS_MM = (300.0, 1000.0, 1600.0)  # ankles, hips, head: a floor cell counts if any is seen
_GRID_MM = 250.0
_MIN_RAY_ANGLE_DEG = 30.0
_MAX_SIDE_MM = 40_000.0  # beyond this the "overlap" is two cameras looking along each other at the horizon
# Cameras that film people stand metres apart: a median distance from the rig's centroid under 0.5 m is a rig
# in cm or m read as mm (a 5 m rig in cm reads as 0.5 m), over 1 km one in mm read as metres.
_MIN_SPREAD_MM = 500.0
_MAX_SPREAD_MM = 1_000_000.0
# A person beyond a side wall of the space still has a root peak, on the wall (JEN's volume ends there), and the
# pose built there lies as far from their detections as they stand outside, so the refinement drops it as a ghost
# (the Pose2Sim demo's person at the back, 0.6-1 m beyond the wall of the 30-degree space: an unheld peak within
# 190 mm of the wall in 97 of 100 frames; none once the space held her). A ghost also lands at a wall now and then
# (the synthetic demo: 7 of 120 frames), so it takes a fifth of the frames.
_WALL_MM = 300.0  # a root peak this near a side wall is "at" it (a root voxel is 200 mm)
_HELD_MM = 500.0  # ... and a tracked root this near it on the floor holds it
_WALL_SHARE = 0.2  # of the frames, and at least _WALL_FRAMES of them
_WALL_FRAMES = 5


def space_rotation(up: np.ndarray) -> np.ndarray:
    """R_world_space (3, 3): columns are the space's x, y (floor) and z (= ``up``) axes in world coordinates.

    The world is never rotated; for an up axis that is a world axis the space's floor axes are world axes too
    (for Panoptic's -y up: space x = world x, space y = world z).
    """
    z = np.asarray(up, dtype=np.float64)
    z = z / np.linalg.norm(z)
    helper = np.eye(3)[int(np.argmin(np.abs(z)))]  # the world axis least aligned with up
    x = helper - z * (helper @ z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=1)


def fit_space(
    cameras: Sequence[Camera],
    *,
    up: str | np.ndarray | None = None,
    voxel_mm: float = VOXEL_MM,
    min_ray_angle_deg: float = _MIN_RAY_ANGLE_DEG,
) -> tuple[Space, str]:
    """The capture space a rig covers, and a one-line report of what was chosen and why.

    The floor area is where at least ``max(2, ceil(V / 2))`` cameras see a person (probed at ankle, hip and
    head height), two of them from directions at least ``min_ray_angle_deg`` apart so that depth is defined; padded by
    0.5 m and rounded outwards to 0.5 m. The height runs from just below the floor to 2.5 m above it.
    ``up`` is "+z", "-y", ... or a vector; by default guessed from how the cameras are held.
    """
    if len(cameras) < 2:
        raise ValueError(f"fitting a capture space needs at least 2 cameras, got {len(cameras)}")
    if up is None:
        up = guess_up_axis(cameras)
    up_vec = up_vector(up) if isinstance(up, str) else np.asarray(up, dtype=np.float64)
    R = space_rotation(up_vec)
    centers_s = np.stack([c.center for c in cameras]) @ R  # (V, 3) camera centres in space axes, world origin
    heights = centers_s[:, 2]
    floor, floor_note = 0.0, "floor at height 0"
    if heights.min() < 500.0:
        # A camera at or below the floor plane z=0: that plane cannot be the floor. Cameras hang at 1-4 m.
        floor = float(heights.min()) - 1500.0
        floor_note = f"floor guessed 1.5 m below the lowest camera ({floor / 1000:.2f} m)"
    need = max(2, int(np.ceil(len(cameras) / 2)))

    # Probe a floor grid around the cameras' footprint; cameras look inwards, so the seen area lies within it.
    lo = centers_s[:, :2].min(axis=0)
    hi = centers_s[:, :2].max(axis=0)
    margin = max(2000.0, 0.5 * float((hi - lo).max()))
    lo, hi = lo - margin, hi + margin
    gx = np.arange(lo[0], hi[0] + _GRID_MM, _GRID_MM)
    gy = np.arange(lo[1], hi[1] + _GRID_MM, _GRID_MM)
    cells = np.stack(np.meshgrid(gx, gy, indexing="ij"), axis=-1).reshape(-1, 2)  # (N, 2) space x, y
    seen = np.ones(len(cells), dtype=bool)
    for height in _PROBE_HEIGHTS_MM:
        points_s = np.concatenate([cells, np.full((len(cells), 1), floor + height)], axis=1)
        points_w = points_s @ R.T  # (N, 3) world mm
        seen &= _triangulable(cameras, points_w, need, min_ray_angle_deg)
    if not seen.any():
        raise ValueError(
            f"no floor area is seen by {need} of the {len(cameras)} cameras with up {_axis_name(up_vec)}: "
            "check the calibration's units and up axis"
        )
    area = cells[seen]
    a_lo, a_hi = area.min(axis=0) - _PAD_MM, area.max(axis=0) + _PAD_MM
    capped = False
    for i in range(2):  # a runaway overlap (cameras sharing a horizon): keep the part around the seen mass
        if a_hi[i] - a_lo[i] > _MAX_SIDE_MM:
            mid = float(np.median(area[:, i]))
            a_lo[i], a_hi[i] = mid - _MAX_SIDE_MM / 2, mid + _MAX_SIDE_MM / 2
            capped = True
    a_lo = np.floor(a_lo / _ROUND_MM) * _ROUND_MM
    a_hi = np.ceil(a_hi / _ROUND_MM) * _ROUND_MM
    z_lo, z_hi = floor - _FLOOR_BELOW_MM, floor - _FLOOR_BELOW_MM + _HEIGHT_MM
    center_s = np.array([(a_lo[0] + a_hi[0]) / 2, (a_lo[1] + a_hi[1]) / 2, (z_lo + z_hi) / 2])
    size = np.array([a_hi[0] - a_lo[0], a_hi[1] - a_lo[1], z_hi - z_lo])
    space = Space.with_voxel_size(R @ center_s, size, voxel_mm, R_world_space=R)
    c = space.center / 1000
    report = (
        f"capture space fitted from {len(cameras)} cameras: {size[0] / 1000:.1f} x {size[1] / 1000:.1f} x "
        f"{size[2] / 1000:.1f} m around ({c[0]:.2f}, {c[1]:.2f}, {c[2]:.2f}) m, up {_axis_name(up_vec)}, "
        f"{floor_note}, floor area seen by >= {need} cameras (two >= {min_ray_angle_deg:g} deg apart)"
        + (f", capped at {_MAX_SIDE_MM / 1000:.0f} m a side" if capped else "")
        + f"; {space.shape[0]}x{space.shape[1]}x{space.shape[2]} voxels of {voxel_mm:g} mm"
    )
    return space, report


def _triangulable(
    cameras: Sequence[Camera], points_world: np.ndarray, need: int, min_ray_angle_deg: float
) -> np.ndarray:
    """Whether each point (N, 3) is seen by ``need`` cameras, two of which view it from directions at least
    ``min_ray_angle_deg`` apart (two nearly parallel rays fix no depth: that is where the far ends of two
    neighbouring cameras' views overlap)."""
    seen = np.stack([visible(cam, torch.from_numpy(points_world)).numpy() for cam in cameras])  # (V, N)
    rays = np.stack([cam.center for cam in cameras])[:, None, :] - points_world[None]  # (V, N, 3)
    rays /= np.linalg.norm(rays, axis=-1, keepdims=True)
    wide = np.zeros(len(points_world), dtype=bool)
    cos_max = np.cos(np.radians(min_ray_angle_deg))
    for i in range(len(cameras)):
        for j in range(i + 1, len(cameras)):
            both = seen[i] & seen[j]
            wide |= both & (np.einsum("nk,nk->n", rays[i], rays[j]) < cos_max)
    return wide & (seen.sum(axis=0) >= need)


def check_rig(
    cameras: Sequence[Camera],
    space: Space | None = None,
    detections: Mapping[str, object] | None = None,
) -> list[str]:
    """Warnings (one line each) about a rig that looks miscalibrated; an empty list when nothing looks wrong.

    ``detections`` maps camera name to ``io.detections.Detections``; their points are checked against the
    camera's image.
    """
    warnings: list[str] = []
    centers = np.stack([c.center for c in cameras])  # (V, 3) mm
    centroid = centers.mean(axis=0)
    if len(cameras) >= 2:
        spread = float(np.median(np.linalg.norm(centers - centroid, axis=1)))
        if spread < _MIN_SPREAD_MM:
            unit = "cm" if spread > 30.0 else "m"
            warnings.append(
                f"cameras are only {spread:.0f} mm from their centroid (median): the calibration looks "
                f"like it is in {unit}, read as mm"
            )
        elif spread > _MAX_SPREAD_MM:
            warnings.append(
                f"cameras are {spread / 1e6:.1f} km from their centroid (median): the calibration's "
                "units look wrong (mm read as metres?)"
            )
    target = space.center if space is not None else centroid
    target_name = "the capture space" if space is not None else "the other cameras"
    for cam in cameras:
        to_target = target - cam.center
        dist = float(np.linalg.norm(to_target))
        if dist < 1e-6:
            continue
        cos = float(cam.optical_axis @ to_target / dist)
        if cos < 0.0:
            warnings.append(
                f"camera {cam.name!r} faces away from {target_name} "
                f"({np.degrees(np.arccos(np.clip(cos, -1, 1))):.0f} degrees off): its rotation may be "
                "inverted (camera-to-world given for world-to-camera?)"
            )
    if space is not None:
        up = space.R_world_space[:, 2]
        # Image "down" (+y of the camera) in world coordinates should point roughly along gravity (-up).
        agree = sum(float(cam.R[1] @ -up) > 0.3 for cam in cameras)
        if agree * 2 < len(cameras):
            guess = guess_up_axis(cameras)
            warnings.append(
                f"only {agree} of {len(cameras)} cameras hold their image upright for up {_axis_name(up)}: "
                f"people would lie down in this space; the cameras suggest up is {guess}"
            )
        below = [cam.name for cam in cameras if float(space.world_to_space(cam.center)[2]) < -space.size[2] / 2]
        if below and len(below) * 2 > len(cameras):
            warnings.append(f"cameras {', '.join(below)} sit below the capture space's floor: is the up axis right?")
    if detections:
        for cam in cameras:
            det = detections.get(cam.name)
            if det is None:
                continue
            w, h = cam.image_size
            outside, total = 0, 0
            for fd in det.frames.values():  # type: ignore[attr-defined]
                # ``joint_peaks``'s points in another order (only counted here), without its loop over joints.
                people = fd.people.reshape(-1, 3)
                pts = np.concatenate([*fd.candidates, people[people[:, 2] > 0]], axis=0)
                total += len(pts)
                outside += int(
                    np.sum((pts[:, 0] < -0.5) | (pts[:, 0] > w - 0.5) | (pts[:, 1] < -0.5) | (pts[:, 1] > h - 0.5))
                )
            if total and outside / total > 0.05:
                warnings.append(
                    f"camera {cam.name!r}: {outside} of {total} detected points lie outside its {w}x{h} image"
                )
    return warnings


def _axis_name(v: np.ndarray) -> str:
    i = int(np.argmax(np.abs(v)))
    if abs(abs(float(v[i])) - 1.0) < 1e-6:
        return ("+" if v[i] > 0 else "-") + "xyz"[i]
    return "(" + ", ".join(f"{x:.2f}" for x in v) + ")"


def outside_the_space(frames: Iterable[tuple[np.ndarray, np.ndarray]], space: Space) -> str | None:
    """A one-line warning where someone seems to stand beyond a side wall of ``space``, else None. ``frames``:
    per frame of a run, its root peaks (K, 3) and its tracked poses' roots (P, 3), world mm. Someone does where,
    in at least a fifth of the frames (and five), a root peak no tracked root holds lies at a side wall (the
    constants above say why)."""
    total, at_wall, where = 0, 0, []
    for peaks, roots in frames:
        total += 1
        if not len(peaks):
            continue
        local = (np.asarray(peaks, np.float64) - space.center) @ space.R_world_space  # (K, 3) space frame
        half = space.size[:2] / 2
        gap = half[None] - np.abs(local[:, :2])  # (K, 2) mm inside each pair of walls
        wall = (gap < _WALL_MM).any(1)
        if len(roots):
            mine = (np.asarray(roots, np.float64) - space.center) @ space.R_world_space
            held = np.linalg.norm(local[:, None, :2] - mine[None, :, :2], axis=-1).min(1) < _HELD_MM
            wall &= ~held
        if wall.any():
            at_wall += 1
            k = int(np.flatnonzero(wall)[0])
            axis = int(np.argmin(gap[k]))
            where.append((axis, float(np.sign(local[k, axis]))))
    if at_wall < max(_WALL_FRAMES, _WALL_SHARE * total):
        return None
    axis, side = max(set(where), key=where.count)
    name = "xy"[axis]
    edge = space.center @ space.R_world_space[:, axis] + side * space.size[axis] / 2
    return (
        f"in {at_wall} of {total} frames a root peak no track holds lies at the capture space's wall (space {name} = "
        f"{edge / 1000:.1f} m): someone may stand outside the space; give session.json a larger one (docs/formats.md)"
    )

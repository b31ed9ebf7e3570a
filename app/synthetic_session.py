"""Synthetic sessions for the app's tests and benchmark: a camera ring, people walking, their detections in
the native format, and (optionally) a results store as a run would write it.

The session folder is a real one (CONTRACT.md section 1: VoxelPose calibration.json, detections/<camera>.json,
written by the library's ``save_calibration`` and ``save_detections``), so it goes through upload,
load_session and the pipeline like any other. The results store is written with the library's own
``ResultsWriter``: poses are the ground truth, track ids the people's indices, voxels a
cloud around each person's joints, occlusion from ``voxeltrack.occlusion``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from voxeltrack.camera import Camera, look_at, project
from voxeltrack.io.calibration import save_calibration
from voxeltrack.io.detections import Detections, FrameDetections, save_detections
from voxeltrack.io.session import write_session_json
from voxeltrack.occlusion import occlusion
from voxeltrack.poses import Poses3D
from voxeltrack.training.synthetic import sample_poses
from voxeltrack.volume import Space


@dataclass(frozen=True)
class SyntheticScene:
    cameras: tuple[Camera, ...]
    joints: np.ndarray  # (T, P, 15, 3) world mm, z up
    space: Space


def make_walking_scene(
    *,
    views: int = 3,
    people: int = 2,
    frames: int = 4,
    image_size: tuple[int, int] = (640, 480),
    voxel_mm: float = 100.0,
    seed: int = 0,
) -> SyntheticScene:
    """People walking slowly on a 6 m x 6 m floor, seen by a ring of cameras 5 m out, 2.6 m up."""
    rng = np.random.default_rng(seed)
    cameras = []
    for v in range(views):
        a = 2 * np.pi * v / views + 0.3
        center = np.array([5000 * np.cos(a), 5000 * np.sin(a), 2600.0])
        cameras.append(
            look_at(str(v), center, np.array([0.0, 0.0, 900.0]), focal=0.8 * image_size[0], image_size=image_size)
        )
    base = sample_poses(rng, people, activities="standing")  # (P, 15, 3), root at the origin
    start = rng.uniform(-2200, 2200, size=(people, 2))
    velocity = rng.normal(0, 15, size=(people, 2))  # mm per frame
    joints = np.zeros((frames, people, 15, 3))
    for t in range(frames):
        offset = np.zeros((people, 1, 3))
        offset[:, 0, :2] = start + velocity * t
        joints[t] = base + offset
    space = Space.with_voxel_size([0, 0, 1000], [8000, 8000, 2000], voxel_mm)
    return SyntheticScene(cameras=tuple(cameras), joints=joints, space=space)


def write_session(folder: Path, scene: SyntheticScene) -> Path:
    """Write the scene as a session folder: calibration.json (VoxelPose) and detections/<camera>.json."""
    folder.mkdir(parents=True, exist_ok=True)
    save_calibration(folder / "calibration.json", scene.cameras, format="voxelpose")
    write_session_json(folder, name=folder.name, frame_rate=25.0, space=(scene.space.center, scene.space.size))
    for cam in scene.cameras:
        w, h = cam.image_size
        frames = {}
        for t in range(scene.joints.shape[0]):
            pixels_t, depth_t = project(cam, torch.from_numpy(scene.joints[t]))
            pixels, depth = pixels_t.numpy(), depth_t.numpy()  # (P, 15, 2), (P, 15) px, mm
            people = []
            for p in range(pixels.shape[0]):
                inside = (depth[p] > 0) & (pixels[p, :, 0] >= 0) & (pixels[p, :, 0] < w)
                inside &= (pixels[p, :, 1] >= 0) & (pixels[p, :, 1] < h)
                if inside.sum() < 8:
                    continue
                kp = np.concatenate([pixels[p], np.where(inside, 0.9, 0.0)[:, None]], axis=1)
                kp[~inside, :2] = 0
                people.append(np.round(kp, 2))  # pixels to 0.01 px
            frames[t] = FrameDetections(people=np.stack(people) if people else np.zeros((0, 15, 3)))
        save_detections(folder / "detections" / f"{cam.name}.json", Detections(cam.name, (w, h), frames))
    return folder


def write_results(
    out_dir: Path,
    scene: SyntheticScene,
    *,
    session: str,
    voxels: int = 2000,
    seed: int = 0,
    stray_peaks: np.ndarray | None = None,
) -> Path:
    """A results store for the scene as a run would write it: ``voxels`` active voxels per frame.
    ``stray_peaks`` (K, 3) world mm: root peaks no pose holds, added to every frame's."""
    from voxeltrack.io.results import FrameRecord, ResultsWriter, RunMeta

    rng = np.random.default_rng(seed)
    meta = RunMeta(session=session, cameras=scene.cameras, space=scene.space, frame_rate=25.0)
    T, P = scene.joints.shape[:2]
    stray = None if stray_peaks is None else np.asarray(stray_peaks, np.float64).reshape(-1, 3)
    with ResultsWriter(out_dir, meta) as writer:
        for t in range(T):
            joints = scene.joints[t]
            poses = Poses3D(joints=joints, scores=np.linspace(0.95, 0.6, P))
            occ = occlusion(poses, scene.cameras)
            index, nearest, dist = _voxel_cloud(rng, scene.space, joints.reshape(-1, 3), voxels)
            writer.write(
                FrameRecord(
                    frame=t,
                    poses=poses,
                    track_ids=np.arange(P),
                    root_peaks=joints[:, 2, :] if stray is None else np.concatenate([joints[:, 2, :], stray]),
                    root_scores=poses.scores if stray is None else np.r_[poses.scores, np.full(len(stray), 0.5)],
                    voxel_index=index,
                    voxel_value=np.clip(1.0 - dist / (4 * dist.mean() + 1e-6), 0.15, 1.0),
                    voxel_joint=nearest % 15,
                    occlusion_weights=occ.weights,
                    occlusion_boxes=occ.boxes,
                    occlusion_depth=occ.depth,
                    linking={"matched": {str(p): p for p in range(P)}},
                )
            )
        writer.finish()
    return out_dir


def _voxel_cloud(rng: np.random.Generator, space: Space, points: np.ndarray, count: int):
    """``count`` distinct voxel indices (N, 3) in a Gaussian cloud around ``points`` (M, 3) world mm, with
    the point each was drawn around (N,) and the distance to it (N,) mm; the cloud widens until it is full."""
    shape = np.asarray(space.shape)
    # Wide enough at the first try for ~count / M voxels around each point.
    spread = float(space.voxel_size.max()) * max(1.5, 0.6 * (count / max(1, points.shape[0])) ** (1 / 3))
    for _ in range(12):
        pick = rng.integers(0, points.shape[0], size=count * 3)
        centers = points[pick] + rng.normal(0, spread, size=(count * 3, 3))
        index = np.clip(np.round(space.world_to_index(centers)), 0, shape - 1).astype(np.int64)
        # Distinct voxels by their flat index: a 1-D unique is ~50x faster than np.unique(axis=0).
        _, first = np.unique(np.ravel_multi_index(index.T, tuple(shape)), return_index=True)
        if first.shape[0] >= count or spread > 4000:
            break
        spread *= 1.5
    keep = first[rng.permutation(first.shape[0])[:count]]
    index, nearest = index[keep], pick[keep]
    dist = np.linalg.norm(space.index_to_world(index.astype(np.float64)) - points[nearest], axis=1)
    return index, nearest, dist

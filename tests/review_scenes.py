"""Tracks with known errors for the review queue's tests: people walking side by side along x, and the
results store of such tracks (cameras and space of the app's synthetic scene)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from voxeltrack.poses import Poses3D
from voxeltrack.tracks import FrameTracks, Tracks
from voxeltrack.training.sequences import template_pose

FRAMES = 40
SWAP_AT = 20
GHOST_AT = 8


def walking(
    *, frames: int = FRAMES, people: int = 2, spacing_mm: float = 700.0, seed: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """Joints (T, P, 15, 3) world mm of people walking along +x at 1 m/s (25 fps), ``spacing_mm`` apart, in
    the middle of a 6 m x 6 m floor, with 10 mm noise; scores (T, P)."""
    rng = np.random.default_rng(seed)
    t = np.arange(frames)[:, None, None, None]
    start = np.zeros((1, people, 1, 3))
    start[0, :, 0, 0] = -800.0
    start[0, :, 0, 1] = (np.arange(people) - (people - 1) / 2) * spacing_mm
    joints = template_pose()[None, None] + start + t * np.array([40.0, 0.0, 0.0])
    joints = joints + rng.normal(0, 10.0, joints.shape)
    return joints, rng.uniform(0.7, 0.95, (frames, people))


def tracks_of(joints: np.ndarray, scores: np.ndarray, ids: np.ndarray | None = None) -> Tracks:
    """Tracks with person p as track ``ids[t, p]`` (default p + 1)."""
    T, P = scores.shape
    ids = np.tile(np.arange(1, P + 1), (T, 1)) if ids is None else ids
    return Tracks(tuple(FrameTracks(t, ids[t], scores[t], joints[t]) for t in range(T)))


def with_errors(*, frames: int = FRAMES) -> Tracks:
    """Two people; tracks 1 and 2 swapped from ``SWAP_AT`` on; a ghost (track 3, 2 frames, weak) at
    ``GHOST_AT``, 2 m to the side."""
    joints, scores = walking(frames=frames)
    ids = np.tile([1, 2], (frames, 1))
    ids[SWAP_AT:] = [2, 1]
    tracks = tracks_of(joints, scores, ids)
    changed = {}
    for t in (GHOST_AT, GHOST_AT + 1):
        ft = tracks.frames[t]
        ghost = ft.joints[0] + np.array([0.0, 2000.0, 0.0])
        changed[t] = FrameTracks(
            t, np.append(ft.ids, 3), np.append(ft.scores, 0.3), np.concatenate([ft.joints, ghost[None]])
        )
    return tracks.replace_frames(changed)


def write_store(out_dir: Path, tracks: Tracks, *, session: str = "demo") -> Path:
    """A results store holding ``tracks`` as a run writes it (no voxels, occlusion or links)."""
    from app.synthetic_session import make_walking_scene
    from voxeltrack.io.results import FrameRecord, ResultsWriter, RunMeta

    scene = make_walking_scene(views=3, people=2, frames=1)
    meta = RunMeta(session=session, cameras=scene.cameras, space=scene.space, frame_rate=25.0)
    with ResultsWriter(out_dir, meta) as writer:
        for ft in tracks.frames:
            writer.write(
                FrameRecord(frame=ft.frame, poses=Poses3D(joints=ft.joints, scores=ft.scores), track_ids=ft.ids)
            )
        writer.finish(tracks)
    return out_dir

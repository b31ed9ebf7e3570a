"""One frame as the app shows it: the stored record of the run joined with the corrected tracks.

The results store keeps the run's track ids; the corrections (the edit journal applied to tracks.json) may
have changed ids or deleted people since. Edits never move a joint, so each corrected person is matched to its
record row by its joints (within ``_MATCH_MM``: tracks.json rounds to 0.01 mm, the store keeps float32); a
record row whose person was deleted is dropped, and poses the tracker left unassigned (``NO_TRACK``) are kept so
that the viewer can show them as "untracked".
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from voxeltrack.camera import Camera, project
from voxeltrack.io.results import FrameRecord
from voxeltrack.overlay import track_hex
from voxeltrack.tracks import NO_TRACK, FrameTracks

from .schemas import FrameOut, PeakOut, PersonOut, PersonView, VoxelsOut

_MATCH_MM = 1.0


@dataclass(frozen=True)
class FrameView:
    """People of one frame after corrections. ``rows`` (P,) is each person's row in ``record`` (-1: none)."""

    frame: int
    ids: np.ndarray  # (P,) int64, NO_TRACK = not in any track
    scores: np.ndarray  # (P,)
    joints: np.ndarray  # (P, J, 3) world mm
    rows: np.ndarray  # (P,) int64
    record: FrameRecord

    def __len__(self) -> int:
        return int(self.ids.shape[0])

    def row_of(self, track_id: int) -> int | None:
        hits = np.flatnonzero(self.ids == track_id)
        return int(hits[0]) if hits.size else None


def frame_view(record: FrameRecord, corrected: FrameTracks | None) -> FrameView:
    """Join a ``FrameRecord`` with the corrected tracks of its frame (None: the tracks lack the frame)."""
    rec_joints = np.asarray(record.poses.joints, dtype=np.float64)  # (R, J, 3)
    rec_ids = np.asarray(record.track_ids)
    tracked_rows = np.flatnonzero(rec_ids != NO_TRACK)
    ids, scores, joints, rows = [], [], [], []
    used = np.zeros(rec_joints.shape[0], dtype=bool)
    if corrected is not None and len(corrected):
        J = min(corrected.joints.shape[1], rec_joints.shape[1])
        # (C, R) largest joint difference between corrected person c and tracked record row r.
        diff = np.abs(corrected.joints[:, None, :J] - rec_joints[None, tracked_rows, :J]).max(axis=(2, 3))
        for c in range(len(corrected)):
            row = -1
            if tracked_rows.size:
                order = np.argsort(diff[c])
                for k in order:
                    if diff[c, k] > _MATCH_MM:
                        break
                    if not used[tracked_rows[k]]:
                        row = int(tracked_rows[k])
                        used[row] = True
                        break
            ids.append(int(corrected.ids[c]))
            scores.append(float(corrected.scores[c]))
            joints.append(corrected.joints[c])
            rows.append(row)
    for r in np.flatnonzero(rec_ids == NO_TRACK):
        ids.append(NO_TRACK)
        scores.append(float(record.poses.scores[r]))
        joints.append(rec_joints[r])
        rows.append(int(r))
    J = rec_joints.shape[1] if not joints else np.asarray(joints[0]).shape[0]
    return FrameView(
        frame=int(record.frame),
        ids=np.asarray(ids, dtype=np.int64),
        scores=np.asarray(scores, dtype=np.float64),
        joints=np.asarray(joints, dtype=np.float64).reshape(-1, J, 3),
        rows=np.asarray(rows, dtype=np.int64),
        record=record,
    )


def top_voxels(record: FrameRecord, limit: int) -> np.ndarray:
    """Indices of the ``limit`` highest-valued active voxels of the record (all of them if fewer)."""
    values = np.asarray(record.voxel_value, dtype=np.float32)
    if values.shape[0] <= limit:
        return np.arange(values.shape[0])
    return np.argpartition(-values, limit - 1)[:limit]


def project_people(view: FrameView, cameras: tuple[Camera, ...]) -> np.ndarray:
    """Pixels (P, V, J, 2) of every joint in every view; NaN where the joint is behind the camera."""
    P, J = view.joints.shape[:2]
    out = np.full((P, len(cameras), J, 2), np.nan)
    if P == 0:
        return out
    points = torch.from_numpy(view.joints.reshape(-1, 3))
    for v, cam in enumerate(cameras):
        pixels, depth = project(cam, points)
        px = pixels.numpy().reshape(P, J, 2)
        px[depth.numpy().reshape(P, J) <= 1.0] = np.nan
        out[:, v] = px
    return out


def frame_json(view: FrameView, meta, *, max_voxels: int) -> FrameOut:
    """The frame as the API returns it (see ``schemas.FrameOut``)."""
    record = view.record
    cameras = tuple(meta.cameras)
    pixels = project_people(view, cameras)
    V = len(cameras)
    has_occ = record.occlusion_weights is not None and record.occlusion_weights.shape[1] == V
    people = []
    for p in range(len(view)):
        row = int(view.rows[p])
        views = []
        for v in range(V):
            box = weight = depth = None
            if has_occ and row >= 0:
                b = record.occlusion_boxes[row, v]
                box = [round(float(x), 1) for x in b] if np.all(np.isfinite(b)) else None
                w = float(record.occlusion_weights[row, v])
                weight = round(w, 3) if np.isfinite(w) else None
                d = float(record.occlusion_depth[row, v])
                depth = round(d, 1) if np.isfinite(d) else None
            joints2d = [
                None if not np.all(np.isfinite(q)) else [round(float(q[0]), 1), round(float(q[1]), 1)]
                for q in pixels[p, v]
            ]
            views.append(PersonView(joints=joints2d, box=box, weight=weight, depth=depth))
        people.append(
            PersonOut(
                id=int(view.ids[p]),
                color=track_hex(int(view.ids[p])),
                score=round(float(view.scores[p]), 4),
                joints=np.round(view.joints[p], 2).tolist(),
                continued=continued_joints(record.linking, row),
                views=views,
            )
        )
    peaks = [
        PeakOut(position=np.round(pos, 1).tolist(), score=round(float(s), 4))
        for pos, s in zip(record.root_peaks, record.root_scores, strict=True)
    ]
    voxels = None
    if max_voxels > 0:
        pick = top_voxels(record, max_voxels)
        index = record.voxel_index[pick].astype(np.float64)
        positions = meta.space.index_to_world(index) if len(pick) else np.zeros((0, 3))
        voxels = VoxelsOut(
            total=int(record.voxel_value.shape[0]),
            positions=np.round(positions, 1).tolist(),
            values=np.round(record.voxel_value[pick].astype(np.float64), 3).tolist(),
            joint=record.voxel_joint[pick].astype(int).tolist(),
            voxel_size=meta.space.voxel_size.tolist(),
        )
    return FrameOut(
        frame=view.frame,
        cameras=[c.name for c in cameras],
        people=people,
        peaks=peaks,
        voxels=voxels,
        linking=dict(record.linking),
    )


def continued_joints(linking, row: int) -> list[int]:
    """The joints of record row ``row`` the continuity stage held or snapped, or the spike filter moved
    (``serial.track_frame`` records them per row; runs from before those stages lack the lists)."""
    if row < 0:
        return []
    joints: set[int] = set()
    for key in ("held", "snapped", "despiked"):
        rows = linking.get(key) or []
        if row < len(rows):
            joints.update(int(j) for j in rows[row])
    return sorted(joints)

"""Tracks: the corrected tracks of a session, one row per identity."""

from __future__ import annotations

import numpy as np
from fastapi import APIRouter

from voxeltrack.overlay import track_hex

from ..deps import AppState
from ..schemas import TrackOut, refusals

router = APIRouter(prefix="/api/sessions/{name}/tracks", tags=["tracks"])


@router.get("", response_model=list[TrackOut], responses=refusals(404))
def list_tracks(name: str, state: AppState) -> list[TrackOut]:
    tracks = state.corrections.tracks(name)
    first: dict[int, int] = {}
    last: dict[int, int] = {}
    count: dict[int, int] = {}
    total: dict[int, float] = {}
    for ft in tracks.frames:
        for i, s in zip(ft.ids.tolist(), ft.scores.tolist(), strict=True):
            first.setdefault(i, ft.frame)
            last[i] = ft.frame
            count[i] = count.get(i, 0) + 1
            total[i] = total.get(i, 0.0) + s
    return [
        TrackOut(
            id=i,
            color=track_hex(i),
            first_frame=first[i],
            last_frame=last[i],
            num_frames=count[i],
            mean_score=round(float(np.float64(total[i] / count[i])), 4),
        )
        for i in sorted(first)
    ]

"""Exports of the corrected tracks: tracks.json, CSV, TRC (zip, one file per track) and keypoints3d (zip)."""

from __future__ import annotations

import json

from fastapi import APIRouter, Response

from voxeltrack.tracks import tracks_to_json

from ..deps import AppState
from ..schemas import Problem

router = APIRouter(prefix="/api/sessions/{name}/exports", tags=["exports"])
_REFUSALS: dict[int | str, dict] = {404: {"model": Problem}}


def _download(data: bytes, media_type: str, filename: str) -> Response:
    return Response(
        data,
        media_type=media_type,
        headers={"Content-Disposition": f'attachment; filename="{filename}"', "Cache-Control": "no-store"},
    )


@router.get(
    "/tracks.json",
    response_class=Response,
    responses={200: {"content": {"application/json": {}}}, **_REFUSALS},
)
def export_tracks_json(name: str, state: AppState) -> Response:
    """The corrected tracks in the tracks.json interchange format (every frame of the session)."""
    doc = tracks_to_json(state.corrections.tracks(name))
    return _download(json.dumps(doc).encode(), "application/json", f"{name}-tracks.json")

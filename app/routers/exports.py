"""Exports of the corrected tracks: tracks.json, CSV, TRC (zip, one file per track) and keypoints3d (zip), each
low-pass filtered where ``?smooth=HZ`` asks for it (``voxeltrack.smooth``; the run's results stay raw).

Files are written by ``voxeltrack.io.export`` into a scratch folder inside the sessions folder (so nothing is
written anywhere else), read back into the response and removed.
"""

from __future__ import annotations

import io
import json
import shutil
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Annotated

from fastapi import APIRouter, Query, Response

from voxeltrack.io.export import up_axis, write_csv, write_easymocap, write_trc
from voxeltrack.smooth import SmoothConfig, smooth_tracks
from voxeltrack.tracks import Tracks, tracks_to_json

from ..deps import AppState
from ..errors import AppError
from ..schemas import download, refusals

router = APIRouter(prefix="/api/sessions/{name}/exports", tags=["exports"])
_REFUSALS = refusals(404, 422)
_DEFAULT_RATE = 25.0
Smooth = Annotated[
    float | None, Query(gt=0, description="low-pass each track's joints at this cut-off, Hz (voxeltrack.smooth)")
]


def _tracks(state: AppState, name: str, smooth: float | None) -> Tracks:
    """The session's corrected tracks, smoothed at ``smooth`` Hz where given."""
    tracks = state.corrections.tracks(name)
    if smooth is None:
        return tracks
    try:
        return smooth_tracks(tracks, _rate(state, name), SmoothConfig(smooth))
    except ValueError as err:
        raise AppError(f"smooth={smooth:g}: {err}", status=422) from None


def _rate(state: AppState, name: str) -> float:
    return state.workspace.results(name).meta.frame_rate or _DEFAULT_RATE


def _scratch(state: AppState, write: Callable[[Path], object]) -> Path:
    work = state.workspace.new_upload_dir()
    try:
        write(work / "out")
    except BaseException:
        shutil.rmtree(work, ignore_errors=True)
        raise
    return work


def _zip_folder(folder: Path, prefix: str) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zf:
        for path in sorted(folder.iterdir()):
            zf.write(path, f"{prefix}/{path.name}")
    return buf.getvalue()


@router.get(
    "/tracks.json", response_class=Response, responses={200: {"content": {"application/json": {}}}, **_REFUSALS}
)
def export_tracks_json(name: str, state: AppState, smooth: Smooth = None) -> Response:
    """The corrected tracks in the tracks.json interchange format (every frame of the session)."""
    doc = tracks_to_json(_tracks(state, name, smooth))
    return download(json.dumps(doc).encode(), "application/json", f"{name}-tracks.json")


@router.get("/tracks.csv", response_class=Response, responses={200: {"content": {"text/csv": {}}}, **_REFUSALS})
def export_csv(name: str, state: AppState, smooth: Smooth = None) -> Response:
    """``frame,id,joint,x,y,z`` rows, world mm."""
    tracks = _tracks(state, name, smooth)
    work = _scratch(state, lambda out: write_csv(out, tracks))
    try:
        return download((work / "out").read_bytes(), "text/csv", f"{name}-tracks.csv")
    finally:
        shutil.rmtree(work, ignore_errors=True)


@router.get("/trc.zip", response_class=Response, responses={200: {"content": {"application/zip": {}}}, **_REFUSALS})
def export_trc(name: str, state: AppState, smooth: Smooth = None) -> Response:
    """One OpenSim TRC per track (metres, OpenSim's Y up), zipped."""
    tracks = _tracks(state, name, smooth)
    rate = _rate(state, name)
    up = up_axis(state.workspace.results(name).meta.space.R_world_space)
    work = _scratch(state, lambda out: write_trc(out, tracks, frame_rate=rate, stem=name, up=up))
    try:
        return download(_zip_folder(work / "out", f"{name}-trc"), "application/zip", f"{name}-trc.zip")
    finally:
        shutil.rmtree(work, ignore_errors=True)


@router.get(
    "/keypoints3d.zip", response_class=Response, responses={200: {"content": {"application/zip": {}}}, **_REFUSALS}
)
def export_keypoints3d(name: str, state: AppState, smooth: Smooth = None) -> Response:
    """EasyMocap keypoints3d: one JSON per frame (metres, BODY_25 order), zipped."""
    tracks = _tracks(state, name, smooth)
    work = _scratch(state, lambda out: write_easymocap(out, tracks))
    try:
        return download(_zip_folder(work / "out", f"{name}-keypoints3d"), "application/zip", f"{name}-keypoints3d.zip")
    finally:
        shutil.rmtree(work, ignore_errors=True)

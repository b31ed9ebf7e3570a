"""Exports of the corrected tracks: tracks.json, CSV, TRC (zip, one file per track) and keypoints3d (zip).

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

from fastapi import APIRouter, Response

from voxeltrack.io.export import up_axis, write_csv, write_easymocap, write_trc
from voxeltrack.tracks import tracks_to_json

from ..deps import AppState
from ..schemas import download, refusals

router = APIRouter(prefix="/api/sessions/{name}/exports", tags=["exports"])
_REFUSALS = refusals(404)
_DEFAULT_RATE = 25.0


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
def export_tracks_json(name: str, state: AppState) -> Response:
    """The corrected tracks in the tracks.json interchange format (every frame of the session)."""
    doc = tracks_to_json(state.corrections.tracks(name))
    return download(json.dumps(doc).encode(), "application/json", f"{name}-tracks.json")


@router.get("/tracks.csv", response_class=Response, responses={200: {"content": {"text/csv": {}}}, **_REFUSALS})
def export_csv(name: str, state: AppState) -> Response:
    """``frame,id,joint,x,y,z`` rows, world mm."""
    tracks = state.corrections.tracks(name)
    work = _scratch(state, lambda out: write_csv(out, tracks))
    try:
        return download((work / "out").read_bytes(), "text/csv", f"{name}-tracks.csv")
    finally:
        shutil.rmtree(work, ignore_errors=True)


@router.get("/trc.zip", response_class=Response, responses={200: {"content": {"application/zip": {}}}, **_REFUSALS})
def export_trc(name: str, state: AppState) -> Response:
    """One OpenSim TRC per track (metres, OpenSim's Y up), zipped."""
    tracks = state.corrections.tracks(name)
    meta = state.workspace.results(name).meta
    rate = meta.frame_rate or _DEFAULT_RATE
    up = up_axis(meta.space.R_world_space)
    work = _scratch(state, lambda out: write_trc(out, tracks, frame_rate=rate, stem=name, up=up))
    try:
        return download(_zip_folder(work / "out", f"{name}-trc"), "application/zip", f"{name}-trc.zip")
    finally:
        shutil.rmtree(work, ignore_errors=True)


@router.get(
    "/keypoints3d.zip", response_class=Response, responses={200: {"content": {"application/zip": {}}}, **_REFUSALS}
)
def export_keypoints3d(name: str, state: AppState) -> Response:
    """EasyMocap keypoints3d: one JSON per frame (metres, BODY_25 order), zipped."""
    tracks = state.corrections.tracks(name)
    work = _scratch(state, lambda out: write_easymocap(out, tracks))
    try:
        return download(_zip_folder(work / "out", f"{name}-keypoints3d"), "application/zip", f"{name}-keypoints3d.zip")
    finally:
        shutil.rmtree(work, ignore_errors=True)

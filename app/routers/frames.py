"""Frames: one frame's results as JSON, the view's picture, and its occlusion overlay."""

from __future__ import annotations

from fastapi import APIRouter, Query, Response

from ..deps import AppState
from ..errors import NotFound
from ..frame_view import frame_json
from ..overlays import overlay_png
from ..schemas import FrameOut, refusals

router = APIRouter(prefix="/api/sessions/{name}/frames", tags=["frames"])
_REFUSALS = refusals(404)


@router.get("/{frame}", response_model=FrameOut, responses=_REFUSALS)
def read_frame(
    name: str,
    frame: int,
    state: AppState,
    voxels: int = Query(2000, ge=0, le=200_000, description="at most this many voxels, the highest first"),
) -> FrameOut:
    """Poses with their corrected track ids, their projections, boxes and occlusion weights in every view,
    root peaks, the highest active voxels and the tracker's linking decision."""
    view, meta = state.frame(name, frame)
    return frame_json(view, meta, max_voxels=voxels)


def _view_index(meta, camera: str) -> int:
    names = [c.name for c in meta.cameras]
    if camera not in names:
        raise NotFound(f"no camera {camera!r}; cameras: {', '.join(names)}")
    return names.index(camera)


@router.get(
    "/{frame}/views/{camera}/image.jpg",
    response_class=Response,
    responses={200: {"content": {"image/jpeg": {}}}, **_REFUSALS},
)
def view_image(
    name: str, frame: int, camera: str, state: AppState, width: int = Query(480, ge=16, le=4096)
) -> Response:
    """The session's own picture of the view at this frame, ``width`` pixels wide (404 when it has none)."""
    state.workspace.path(name)
    data = state.frame_images.jpeg(name, camera, frame, width=width)
    return Response(data, media_type="image/jpeg", headers={"Cache-Control": "max-age=3600"})


@router.get(
    "/{frame}/views/{camera}/occlusion.png",
    response_class=Response,
    responses={200: {"content": {"image/png": {}}}, **_REFUSALS},
)
def view_occlusion(name: str, frame: int, camera: str, state: AppState, selected: int | None = None) -> Response:
    """Each person's visible mask in the view, in its track's colour (the selected track in yellow), at 1/8
    of the image's resolution: stretch it over the view."""
    view, meta = state.frame(name, frame)
    v = _view_index(meta, camera)
    png = overlay_png(view, v, tuple(c.image_size for c in meta.cameras), selected=selected)
    return Response(png, media_type="image/png", headers={"Cache-Control": "no-store"})

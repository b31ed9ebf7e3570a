"""The 3D scene's client page (viser's own, from the installed wheel) and the scene's state."""

from __future__ import annotations

from functools import cache
from pathlib import Path

import viser
from fastapi import APIRouter, Request
from fastapi.responses import HTMLResponse

from ..deps import AppState
from ..schemas import ViewerClientOut, ViewerOut

router = APIRouter(tags=["viewer"])


@cache
def _client_html() -> str:
    # The client must come from the installed viser: its websocket subprotocol names viser's version and
    # the server refuses any other.
    return (Path(viser.__file__).resolve().parent / "client" / "build" / "index.html").read_text(encoding="utf-8")


@router.get("/viewer/", response_class=HTMLResponse, include_in_schema=False)
def viewer_page() -> HTMLResponse:
    """viser's client, served from this origin so that it shares localStorage with the web page; open it as
    ``/viewer/?websocket=ws://HOST:PORT`` with the port of ``GET /api/viewer``."""
    return HTMLResponse(_client_html(), headers={"Cache-Control": "no-cache"})


@router.get("/api/viewer", response_model=ViewerOut)
def viewer_info(request: Request, state: AppState) -> ViewerOut:
    scene = state.scene
    return ViewerOut(available=scene is not None, port=None if scene is None else scene.port, client_url="/viewer/")


@router.get("/api/viewer/clients", response_model=list[ViewerClientOut])
def viewer_clients(state: AppState) -> list[ViewerClientOut]:
    """The browsers connected to the scene, each with its own session, frame, selection and camera."""
    return [] if state.scene is None else state.scene.client_states()

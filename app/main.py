"""The app: ``create_app(settings)`` builds it (one per test, over a temporary sessions folder), ``serve``
runs it with uvicorn next to the 3D scene's viser server."""

from __future__ import annotations

import contextlib
import dataclasses
import logging
from collections.abc import AsyncIterator, Iterator
from pathlib import Path

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import FileResponse, HTMLResponse, JSONResponse
from fastapi.staticfiles import StaticFiles

from voxeltrack.edits import EditError
from voxeltrack.errors import VoxelTrackError

from .corrections import Corrections
from .deps import State
from .errors import AppError
from .images import FrameImages
from .jobs import JobRunner
from .reviews import Reviews
from .routers import edits, exports, frames, review, runs, sessions, tracks, viewer
from .settings import Settings
from .workspace import Workspace

STATIC = Path(__file__).resolve().parents[1] / "static"
log = logging.getLogger("voxeltrack.app")


def create_app(settings: Settings | None = None) -> FastAPI:
    """A fresh app over ``settings.sessions_dir``; the 3D scene starts with it when ``viser_port`` is set."""
    settings = settings or Settings()
    workspace = Workspace(settings.sessions_dir)
    state = State(
        settings=settings,
        workspace=workspace,
        jobs=JobRunner(workspace, runner=settings.runner, on_end=lambda name: state.notify_changed(name)),
        corrections=Corrections(workspace),
        frame_images=FrameImages(workspace),
    )
    state.reviews = Reviews(workspace, state.corrections)
    state.listeners.append(state.reviews.warm)  # a run ended or an edit: the queue follows in the background

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        interrupted = state.jobs.recover()
        for name in workspace.names():
            if workspace.has_results(name):
                state.reviews.warm(name)
        if interrupted:
            log.warning("runs interrupted by the last shutdown: %s", ", ".join(interrupted))
        if settings.viser_port is not None:
            from .scene import SceneServer

            state.scene = SceneServer(state, host=settings.host, port=settings.viser_port)
            state.listeners.append(state.scene.session_changed)
        try:
            yield
        finally:
            state.jobs.shutdown()
            if state.scene is not None:
                state.scene.stop()
                state.scene = None

    app = FastAPI(
        title="VoxelTrack",
        summary="Inspect and correct multi-person 3D pose tracks.",
        version="0.1.0",
        lifespan=lifespan,
    )
    app.state.voxeltrack = state

    @app.exception_handler(AppError)
    async def _app_error(request: Request, exc: AppError) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=exc.status)

    @app.exception_handler(VoxelTrackError)
    async def _bad_input(request: Request, exc: VoxelTrackError) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=422)

    @app.exception_handler(EditError)
    async def _bad_edit(request: Request, exc: EditError) -> JSONResponse:
        return JSONResponse({"detail": " ".join(str(exc).split())}, status_code=409)

    @app.exception_handler(RequestValidationError)
    async def _bad_request(request: Request, exc: RequestValidationError) -> JSONResponse:
        # One line, like every other refusal; the structured errors follow for programs.
        first = exc.errors()[0] if exc.errors() else {}
        where = ".".join(str(p) for p in first.get("loc", ()) if p != "body")
        line = f"{where}: {first.get('msg', 'invalid request')}" if where else first.get("msg", "invalid request")
        return JSONResponse({"detail": line, "errors": exc.errors()}, status_code=422)

    for module in (sessions, runs, frames, tracks, edits, exports, review, viewer):
        app.include_router(module.router)

    @app.get("/", include_in_schema=False)
    def index() -> FileResponse:
        return FileResponse(STATIC / "index.html", headers={"Cache-Control": "no-store"})

    @app.get("/healthz", include_in_schema=False)
    def healthz() -> HTMLResponse:
        return HTMLResponse("ok")

    app.mount("/static", StaticFiles(directory=STATIC), name="static")
    return app


@contextlib.contextmanager
def serving(settings: Settings) -> Iterator[tuple[str, State]]:
    """Run the app in a thread of this process (tests, benchmark): ``(base_url, state)``, stopped on exit."""
    import threading
    import time

    import uvicorn

    app = create_app(settings)
    server = uvicorn.Server(uvicorn.Config(app, host=settings.host, port=settings.port, log_level="warning"))
    thread = threading.Thread(target=server.run, daemon=True, name="uvicorn")
    thread.start()
    deadline = time.monotonic() + 60
    while not server.started:
        if time.monotonic() > deadline or not thread.is_alive():
            raise RuntimeError(f"the app did not start on {settings.host}:{settings.port}")
        time.sleep(0.05)
    try:
        yield f"http://{settings.host}:{settings.port}", app.state.voxeltrack
    finally:
        server.should_exit = True
        thread.join(timeout=30)


def serve(
    host: str = "127.0.0.1",
    port: int = 8000,
    sessions_dir: str | Path = "sessions",
    *,
    viser_port: int | None = 8080,
    max_upload_bytes: int | None = None,
) -> None:
    """Run the app (uvicorn) and its 3D scene (viser) until interrupted."""
    import uvicorn

    settings = Settings(sessions_dir=Path(sessions_dir), host=host, port=port, viser_port=viser_port)
    if max_upload_bytes is not None:
        settings = dataclasses.replace(settings, max_upload_bytes=max_upload_bytes)
    app = create_app(settings)
    print(f"VoxelTrack: http://{host}:{port}/  (sessions in {Path(sessions_dir).resolve()})")
    uvicorn.run(app, host=host, port=port, log_level="info")

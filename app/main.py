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
from .jobs import ClusterSettings, JobRunner
from .reviews import Reviews
from .routers import edits, exports, frames, review, runs, sessions, tracks, viewer
from .schemas import ValidationProblem
from .security import Guard, GuardMiddleware
from .settings import Settings
from .workspace import Workspace

STATIC = Path(__file__).resolve().parent / "static"  # package data: the wheel ships the page
log = logging.getLogger("voxeltrack.app")


def create_app(settings: Settings | None = None) -> FastAPI:
    """A fresh app over ``settings.sessions_dir``; the 3D scene starts with it when ``viser_port`` is set."""
    settings = settings or Settings()
    guard = Guard(token=settings.token, allowed_hosts=settings.allowed_hosts)
    workspace = Workspace(settings.sessions_dir)
    corrections = Corrections(workspace)
    state = State(
        settings=settings,
        workspace=workspace,
        jobs=JobRunner(
            workspace,
            runner=settings.runner,
            on_end=lambda name: state.notify_changed(name),
            cluster=ClusterSettings(settings.run_workers, settings.run_scheduler, settings.run_chunk_frames),
        ),
        corrections=corrections,
        frame_images=FrameImages(workspace),
        reviews=Reviews(workspace, corrections),
    )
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

            state.scene = SceneServer(state, host=settings.host, port=settings.viser_port, guard=guard)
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
        return JSONResponse({"detail": workspace.public(str(exc))}, status_code=exc.status)

    @app.exception_handler(VoxelTrackError)
    async def _bad_input(request: Request, exc: VoxelTrackError) -> JSONResponse:
        return JSONResponse({"detail": workspace.public(" ".join(str(exc).split()))}, status_code=422)

    @app.exception_handler(EditError)
    async def _bad_edit(request: Request, exc: EditError) -> JSONResponse:
        return JSONResponse({"detail": " ".join(str(exc).split())}, status_code=409)

    @app.exception_handler(RequestValidationError)
    async def _bad_request(request: Request, exc: RequestValidationError) -> JSONResponse:
        # One line, like every other refusal; the structured errors follow for programs, without the input
        # (which may be bytes that JSON cannot hold, or a large body).
        errors = [
            {"loc": [str(p) for p in e.get("loc", ())], "msg": str(e.get("msg", "")), "type": str(e.get("type", ""))}
            for e in exc.errors()
        ]
        first = errors[0] if errors else {"loc": [], "msg": "invalid request"}
        where = ".".join(p for p in first["loc"] if p != "body")
        line = " ".join(f"{where}: {first['msg']}".split()) if where else str(first["msg"])
        return JSONResponse({"detail": line, "errors": errors}, status_code=422)

    @app.exception_handler(Exception)
    async def _unexpected(request: Request, exc: Exception) -> JSONResponse:
        # A bug, not the client's fault: logged in full here, one line without server paths to the client.
        log.exception("%s %s failed", request.method, request.url.path)
        return JSONResponse({"detail": f"internal error ({type(exc).__name__}); see the server's log"}, 500)

    for module in (sessions, runs, frames, tracks, edits, exports, review, viewer):
        app.include_router(module.router)

    @app.get("/", include_in_schema=False)
    def index() -> FileResponse:
        return FileResponse(STATIC / "index.html", headers={"Cache-Control": "no-store"})

    @app.get("/healthz", include_in_schema=False)
    def healthz() -> HTMLResponse:
        return HTMLResponse("ok")

    app.mount("/static", StaticFiles(directory=STATIC), name="static")
    # Outermost, so that every route, present or added later, is behind it.
    app.add_middleware(GuardMiddleware, guard=guard)
    _document_refusals(app)
    return app


def _document_refusals(app: FastAPI) -> None:
    """The OpenAPI schema with the 422 the app really sends (a one-line ``detail``), not FastAPI's default."""
    from fastapi.openapi.utils import get_openapi

    def openapi() -> dict:
        if app.openapi_schema is None:
            schema = get_openapi(title=app.title, version=app.version, summary=app.summary, routes=app.routes)
            ref = {"$ref": "#/components/schemas/ValidationProblem"}
            for item in schema.get("paths", {}).values():
                for op in item.values():
                    refusal = op.get("responses", {}).get("422")
                    if refusal is not None:
                        refusal["content"] = {"application/json": {"schema": ref}}
            components = schema.setdefault("components", {}).setdefault("schemas", {})
            problem = ValidationProblem.model_json_schema(ref_template="#/components/schemas/{model}")
            components.update(problem.pop("$defs", {}))
            components["ValidationProblem"] = problem
            components.pop("HTTPValidationError", None)
            components.pop("ValidationError", None)
            # So that /docs has an "Authorize" button, and clients know what every /api/ call needs.
            schema["components"]["securitySchemes"] = {
                "token": {"type": "http", "scheme": "bearer", "description": "the token the server printed"}
            }
            for path, item in schema.get("paths", {}).items():
                if path.startswith("/api/"):
                    for op in item.values():
                        op["security"] = [{"token": []}]
            app.openapi_schema = schema
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]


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
    allow_hosts: tuple[str, ...] = (),
) -> None:
    """Run the app (uvicorn) and its 3D scene (viser) until interrupted."""
    import uvicorn

    settings = Settings(sessions_dir=Path(sessions_dir), host=host, port=port, viser_port=viser_port)
    settings = dataclasses.replace(settings, allowed_hosts=settings.allowed_hosts + tuple(allow_hosts))
    if max_upload_bytes is not None:
        settings = dataclasses.replace(settings, max_upload_bytes=max_upload_bytes)
    app = create_app(settings)
    print(f"VoxelTrack: {settings.url}  (sessions in {Path(sessions_dir).resolve()})", flush=True)
    uvicorn.run(app, host=host, port=port, log_level="info")

"""Sessions: list, upload (one archive, or multipart files), inspect, delete."""

from __future__ import annotations

import shutil
from functools import partial
from pathlib import Path

from fastapi import APIRouter, Query, Request, Response
from python_multipart.exceptions import FormParserError
from python_multipart.multipart import FormParser, parse_options_header
from starlette.concurrency import run_in_threadpool

from voxeltrack.errors import VoxelTrackError

from ..deps import AppState
from ..errors import Conflict
from ..schemas import CameraOut, SessionDetail, SessionSummary, SpaceOut, job_out, refusals
from ..uploads import Limits, SessionLimits, UploadError, check_session_name, place_files, unpack_archive

router = APIRouter(prefix="/api/sessions", tags=["sessions"])

_ARCHIVE_TYPES = (
    "application/zip",
    "application/x-zip-compressed",
    "application/x-tar",
    "application/gzip",
    "application/x-gzip",
    "application/x-compressed-tar",
    "application/octet-stream",
)
_REFUSALS = refusals(400, 404, 409, 411, 413, 415, 422)


def summary(state: AppState, name: str, *, detail: bool = False) -> SessionSummary | SessionDetail:
    job = job_out(state.jobs.status(name))
    has_results = state.workspace.has_results(name)
    try:
        session = state.workspace.session(name)
    except VoxelTrackError as e:
        cls = SessionDetail if detail else SessionSummary
        error = state.workspace.public(str(e))
        return cls(name=name, cameras=[], num_frames=0, has_results=has_results, job=job, error=error)
    cameras = [c.name for c in session.cameras]
    if not detail:
        return SessionSummary(
            name=name, cameras=cameras, num_frames=session.num_frames, has_results=has_results, job=job
        )
    space = session.space
    return SessionDetail(
        name=name,
        cameras=cameras,
        num_frames=session.num_frames,
        has_results=has_results,
        job=job,
        camera_params=[
            CameraOut(
                name=c.name,
                K=c.K.tolist(),
                R=c.R.tolist(),
                t=c.t.tolist(),
                dist=c.dist.tolist(),
                image_size=c.image_size,
                center=c.center.tolist(),
            )
            for c in session.cameras
        ],
        space=SpaceOut(
            center=space.center.tolist(),
            size=space.size.tolist(),
            shape=space.shape,
            R_world_space=space.R_world_space.tolist(),
        ),
        has_images=state.frame_images.available(name),
        calibration_format=session.calibration.format,
    )


@router.get("", response_model=list[SessionSummary])
def list_sessions(state: AppState) -> list[SessionSummary]:
    return [summary(state, name) for name in state.workspace.names()]


@router.post(
    "",
    status_code=201,
    response_model=SessionDetail,
    responses=_REFUSALS,
    openapi_extra={
        "requestBody": {
            "description": "Either the archive itself as the body (zip, tar, tar.gz; name in ?name=), or "
            "multipart/form-data with a 'name' field and one 'archive' file or many 'files' whose file names "
            "are their paths inside the session (calibration.json, detections/0.json, ...).",
            "content": {
                "application/zip": {"schema": {"type": "string", "format": "binary"}},
                "application/gzip": {"schema": {"type": "string", "format": "binary"}},
                "application/x-tar": {"schema": {"type": "string", "format": "binary"}},
                "multipart/form-data": {
                    "schema": {
                        "type": "object",
                        "properties": {
                            "name": {"type": "string"},
                            "archive": {"type": "string", "format": "binary"},
                            "files": {"type": "array", "items": {"type": "string", "format": "binary"}},
                        },
                    }
                },
            },
        }
    },
)
async def upload_session(
    request: Request, state: AppState, name: str | None = Query(None, description="the new session's name")
) -> SessionDetail:
    settings = state.settings
    quota_left = settings.max_sessions_bytes - await run_in_threadpool(state.workspace.used_bytes)
    if quota_left <= 0:
        raise UploadError(
            f"the sessions folder is full (its quota is {settings.max_sessions_bytes} bytes): delete sessions first",
            status=413,
        )
    limits = Limits(
        max_unpacked_bytes=settings.max_unpacked_bytes,
        max_files=settings.max_upload_files,
        quota_left_bytes=quota_left,
    )
    session_limits = SessionLimits(max_frames=settings.max_frames, max_space_mm=settings.max_space_mm)
    declared = request.headers.get("content-length")
    if declared is not None and declared.isdigit() and int(declared) > settings.max_upload_bytes:
        raise UploadError(
            f"the upload is {declared} bytes, more than the limit of {settings.max_upload_bytes}", status=413
        )
    work = state.workspace.new_upload_dir()
    try:
        content_type, options = parse_options_header(request.headers.get("content-type", ""))
        ctype = content_type.decode("latin-1").lower()
        tree = work / "tree"
        tree.mkdir()
        if ctype == "multipart/form-data":
            fields, files = await _receive_multipart(request, work, options, settings.max_upload_bytes, limits)
            name = fields.get("name") or name
            archives = [p for field, _, p in files if field == "archive"]
            plain = [(fname, p) for field, fname, p in files if field != "archive"]
            if archives and plain:
                raise UploadError("send either one 'archive' or 'files', not both")
            if len(archives) > 1:
                raise UploadError("send one archive per session")
            if name is None:
                raise UploadError("the upload needs a session 'name'")
            check_session_name(name)
            if archives:
                await run_in_threadpool(unpack_archive, archives[0], tree, limits=limits)
            elif plain:
                await run_in_threadpool(place_files, plain, tree, limits=limits)
            else:
                raise UploadError("the upload holds no files: send an 'archive' or 'files'")
        elif ctype in _ARCHIVE_TYPES or ctype == "":
            if name is None:
                raise UploadError("the upload needs a session name: ?name=...")
            check_session_name(name)
            archive = work / "upload"
            await _receive_body(request, archive, settings.max_upload_bytes)
            await run_in_threadpool(unpack_archive, archive, tree, limits=limits)
        else:
            raise UploadError(
                f"cannot take an upload of type {ctype!r}: send a zip or tar archive, or multipart/form-data",
                status=415,
            )
        await run_in_threadpool(partial(state.workspace.install, limits=session_limits), tree, name)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    result = summary(state, name, detail=True)
    assert isinstance(result, SessionDetail)
    return result


async def _receive_body(request: Request, dest: Path, max_bytes: int) -> None:
    """Stream the request body into ``dest``, stopping at ``max_bytes``."""
    size = 0
    with open(dest, "wb") as f:
        async for chunk in request.stream():
            size += len(chunk)
            if size > max_bytes:
                raise UploadError(f"the upload is more than the limit of {max_bytes} bytes", status=413)
            f.write(chunk)


async def _receive_multipart(
    request: Request, work: Path, options: dict, max_bytes: int, limits: Limits
) -> tuple[dict[str, str], list[tuple[str, str, Path]]]:
    """Parse a multipart body as it streams in, file parts written straight into ``work`` (never to the
    system's temporary folder). Returns the text fields and (field, file name, path) of each file."""
    boundary = options.get(b"boundary")
    if not boundary:
        raise UploadError("multipart upload without a boundary")
    fields: dict[str, str] = {}
    files: list[tuple[str, str, Path]] = []
    parts = work / "parts"
    parts.mkdir()

    def on_field(field) -> None:
        if len(fields) > 100:
            raise UploadError("too many form fields")
        fields[_text(field.field_name, "field name")] = (field.value or b"").decode("utf-8", errors="replace")

    def on_file(file) -> None:
        if len(files) >= limits.max_files:
            raise UploadError(f"the upload holds more than {limits.max_files} files", status=413)
        if file.in_memory:
            file.flush_to_disk()
        file.file_object.close()
        files.append(
            (
                _text(file.field_name, "field name"),
                (file.file_name or b"").decode("utf-8", errors="replace"),
                Path(
                    file.actual_file_name.decode()
                    if isinstance(file.actual_file_name, bytes)
                    else file.actual_file_name
                ),
            )
        )

    parser = FormParser(
        "multipart/form-data",
        on_field,
        on_file,
        boundary=boundary,
        config={"UPLOAD_DIR": str(parts), "UPLOAD_DELETE_TMP": False, "MAX_MEMORY_FILE_SIZE": 1 << 20},
    )
    size = 0
    try:
        async for chunk in request.stream():
            size += len(chunk)
            if size > max_bytes:
                raise UploadError(f"the upload is more than the limit of {max_bytes} bytes", status=413)
            parser.write(chunk)
        parser.finalize()
    except FormParserError as e:  # the parser's own errors, e.g. a body that does not match the boundary
        raise UploadError(f"malformed multipart body: {' '.join(str(e).split()) or type(e).__name__}") from None
    return fields, files


def _text(raw: bytes | None, what: str) -> str:
    try:
        return (raw or b"").decode("utf-8")
    except UnicodeDecodeError:
        raise UploadError(f"multipart {what} {raw!r} is not UTF-8") from None


@router.get("/{name}", response_model=SessionDetail, responses=_REFUSALS)
def inspect_session(name: str, state: AppState) -> SessionDetail:
    state.workspace.path(name)
    result = summary(state, name, detail=True)
    assert isinstance(result, SessionDetail)
    return result


@router.delete("/{name}", status_code=204, responses=_REFUSALS)
def delete_session(name: str, state: AppState) -> Response:
    state.workspace.path(name)
    job = state.jobs.status(name)
    if job is not None and job.active:
        raise Conflict(f"session {name!r} has a run in progress: cancel it before deleting the session")
    state.workspace.delete(name)
    state.notify_changed(name)
    return Response(status_code=204)

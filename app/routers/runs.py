"""Runs: start one, read its state, follow its progress as server-sent events, cancel it."""

from __future__ import annotations

import asyncio
import json
from collections.abc import AsyncIterator

from fastapi import APIRouter, Request
from fastapi.responses import StreamingResponse
from starlette.concurrency import run_in_threadpool

from ..deps import AppState
from ..errors import NotFound
from ..jobs import TERMINAL, read_job
from ..schemas import JobOut, job_out, refusals

router = APIRouter(prefix="/api/sessions/{name}/run", tags=["runs"])
_REFUSALS = refusals(404, 409)
# How often (s) the progress stream looks at the job file, and how often it says it is still there.
_POLL_S = 0.2
_HEARTBEAT_S = 10.0


@router.post("", status_code=202, response_model=JobOut, responses=_REFUSALS)
def start_run(name: str, state: AppState) -> JobOut:
    """Start the pipeline on the session (409 while a run of it is in progress). A finished, failed,
    cancelled or interrupted run is simply run again."""
    job = job_out(state.jobs.start(name))
    assert job is not None
    return job


@router.get("", response_model=JobOut, responses=_REFUSALS)
def run_status(name: str, state: AppState) -> JobOut:
    job = job_out(state.jobs.status(name))
    if job is None:
        raise NotFound(f"session {name!r} has not been run")
    return job


@router.post("/cancel", response_model=JobOut, responses=_REFUSALS)
async def cancel_run(name: str, state: AppState) -> JobOut:
    job = job_out(await run_in_threadpool(state.jobs.cancel, name))
    assert job is not None
    return job


@router.get(
    "/events",
    responses={
        200: {"content": {"text/event-stream": {}}, "description": "'progress' events with a JobOut as data"},
        **_REFUSALS,
    },
)
async def run_events(name: str, request: Request, state: AppState) -> StreamingResponse:
    """The run's state as server-sent events: one 'progress' event each time it changes, the last one when
    the run ends (done, failed, cancelled or interrupted), then the stream closes."""
    path = state.workspace.job_file(name)

    async def events() -> AsyncIterator[str]:
        last: str | None = None
        quiet = 0.0
        while True:
            job = read_job(path)
            data = json.dumps(job_out(job).model_dump()) if job is not None else "null"  # type: ignore[union-attr]
            if data != last:
                last = data
                quiet = 0.0
                yield f"event: progress\ndata: {data}\n\n"
            if job is None or job.state in TERMINAL:
                return
            if await request.is_disconnected():
                return
            await asyncio.sleep(_POLL_S)
            quiet += _POLL_S
            if quiet >= _HEARTBEAT_S:
                quiet = 0.0
                yield ": still running\n\n"

    return StreamingResponse(
        events(),
        media_type="text/event-stream",
        headers={"Cache-Control": "no-store", "X-Accel-Buffering": "no"},
    )

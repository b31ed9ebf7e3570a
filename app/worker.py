"""The process that runs the pipeline for one session: ``python -m app.worker [--runner mod:fn] SESSION``.

It writes its own progress to ``SESSION/.job.json`` (see jobs.py), runs into a fresh folder next to
``SESSION/results`` and swaps it into place only when the run finished, so the results being viewed stay
whole until the new ones are complete. SIGTERM asks the run to stop at its next ``should_stop`` check; a
worker whose server went away (its parent changed) stops the same way and reports the run interrupted.
"""

from __future__ import annotations

import argparse
import importlib
import os
import shutil
import signal
import sys
import time
import traceback
from dataclasses import replace
from pathlib import Path

from voxeltrack.errors import VoxelTrackError
from voxeltrack.executor import ExecutorConfig
from voxeltrack.io.atomic import fsync_tree, replace_dir, temp_sibling

from .jobs import Job, JobState, read_job, remove_stale_runs, write_job
from .workspace import JOB_FILE, JOURNAL, RESULTS, public_message

# At most this often (s) does progress reach the job file: progress may be reported per frame.
_PROGRESS_EVERY_S = 0.2
PIPELINE_RUNNER = "voxeltrack.pipeline:run_session"


def load_runner(spec: str):
    """The function named by ``module:function``."""
    module, _, func = spec.partition(":")
    return getattr(importlib.import_module(module), func)


class _Stop:
    def __init__(self) -> None:
        self.signalled = False
        self.parent = os.getppid()

    @property
    def orphaned(self) -> bool:
        return os.getppid() != self.parent

    def __call__(self) -> bool:
        return self.signalled or self.orphaned


def run(
    session_dir: Path, runner_spec: str, *, execution: ExecutorConfig | None = None, cache_dir: Path | None = None
) -> int:
    """``cache_dir``: where the pipeline's 2D front end finds its model (``voxeltrack.paths``; the worker's
    program passes the cache its environment names, as ``voxeltrack run`` does)."""
    from functools import partial

    from voxeltrack.io.session import load_session
    from voxeltrack.pipeline import default_frontend, space_warning

    job_path = session_dir / JOB_FILE
    job = read_job(job_path) or Job(state="queued", created=time.time())
    job = replace(
        job, state="running", started=time.time(), pid=os.getpid(), stage="loading", done=0, total=0, warnings=()
    )
    write_job(job_path, job)

    stop = _Stop()
    signal.signal(signal.SIGTERM, lambda *_: setattr(stop, "signalled", True))
    last_write = 0.0

    def progress(stage: str, done: int, total: int) -> None:
        nonlocal job, last_write
        now = time.monotonic()
        changed = stage != job.stage or done >= total
        job = replace(job, stage=stage, done=int(done), total=int(total))
        if changed or now - last_write >= _PROGRESS_EVERY_S:
            write_job(job_path, job)
            last_write = now

    results = session_dir / RESULTS
    remove_stale_runs(session_dir)
    out_dir = temp_sibling(results, tag="run")
    out_dir.mkdir()
    try:
        runner = load_runner(runner_spec)
        session = load_session(session_dir)
        job = replace(job, warnings=session.warnings)
        write_job(job_path, job)
        # Only a run sent to a cluster passes ``execution``, and only the pipeline gets the front end made from the
        # cache: stand-in runners need not know of either.
        extra: dict = {} if execution is None else {"execution": execution}
        if runner_spec == PIPELINE_RUNNER:
            extra["frontend_factory"] = partial(default_frontend, cache_dir=cache_dir)
        runner(session, out_dir, progress=progress, should_stop=stop, **extra)
        if stop():
            raise _Stopped
        wall = space_warning(out_dir)
        if wall:
            job = replace(job, warnings=(*job.warnings, wall))
        fsync_tree(out_dir)
        _archive_journal(session_dir)
        replace_dir(out_dir, results)
    except BaseException as e:  # every way a run ends goes into the job file
        shutil.rmtree(out_dir, ignore_errors=True)
        state: JobState
        if stop.orphaned:
            state, error = "interrupted", "the server stopped during the run"
        elif stop.signalled or isinstance(e, _Stopped):
            state, error = "cancelled", None
        else:
            state, error = "failed", public_message(_one_line(e), session_dir.parent)
            traceback.print_exc()
        write_job(job_path, replace(job, state=state, error=error, finished=time.time()))
        return 0 if state == "cancelled" else 1
    write_job(job_path, replace(job, state="done", error=None, finished=time.time()))
    return 0


class _Stopped(Exception):
    pass


def _archive_journal(session_dir: Path) -> None:
    """Keep the edits made on the old results: new results get new track ids, so the journal no longer
    applies, but the corrections a person made are worth keeping to look at."""
    journal = session_dir / JOURNAL
    if journal.exists():
        archive = session_dir / "edits-archive"
        archive.mkdir(exist_ok=True)
        shutil.move(journal, archive / time.strftime("edits-%Y%m%d-%H%M%S.jsonl"))
    review = session_dir / "review.json"  # its flags name the old tracks too
    if review.exists():
        archive = session_dir / "edits-archive"
        archive.mkdir(exist_ok=True)
        shutil.move(review, archive / time.strftime("review-%Y%m%d-%H%M%S.json"))


def _one_line(e: BaseException) -> str:
    if isinstance(e, VoxelTrackError):
        return str(e)
    text = " ".join(str(e).split())
    return f"{type(e).__name__}: {text}" if text else type(e).__name__


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m app.worker")
    parser.add_argument("--runner", default=PIPELINE_RUNNER)
    parser.add_argument("--scheduler", default=None, help="the Dask scheduler for the per-frame work")
    parser.add_argument("--chunk-frames", type=int, default=64)
    parser.add_argument("session", type=Path)
    args = parser.parse_args(argv)
    execution = None
    if args.scheduler:
        execution = ExecutorConfig(scheduler=args.scheduler, chunk_frames=args.chunk_frames)
    from voxeltrack.paths import cache_dir

    return run(args.session.resolve(), args.runner, execution=execution, cache_dir=cache_dir(os.environ))


if __name__ == "__main__":
    sys.exit(main())

"""Runs of the pipeline, one worker process per run, with their state on disk in ``SESSION/.job.json``.

Why a subprocess and not a thread: the pipeline holds the GIL for much of its Python-level work, which would
stall the web server and the 3D scene while a run goes on; a process keeps them responsive, makes cancelling a
signal (SIGTERM asks the pipeline to stop at its next check, SIGKILL follows if it does not), and a crash in
the run (out of memory, a native fault) cannot take the server with it. The worker (``app.worker``) writes its
progress to the job file itself, so the file is the one source of truth: the API and the progress stream read
it, and a server restarted mid-run finds the run there and marks it ``interrupted``.

States: queued -> running -> done | failed | cancelled | interrupted. A run is "active" while queued or
running;
a session has at most one active run.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any, Literal

from voxeltrack.io.atomic import write_text

from .errors import Conflict, NotFound
from .workspace import RESULTS, Workspace

JobState = Literal["queued", "running", "done", "failed", "cancelled", "interrupted"]
ACTIVE: tuple[str, ...] = ("queued", "running")
TERMINAL: tuple[str, ...] = ("done", "failed", "cancelled", "interrupted")
# Seconds a worker gets to stop after SIGTERM before it is killed.
CANCEL_GRACE_S = 5.0
LOG_FILE = ".job.log"
_INTERRUPTED = "the server stopped during the run"
_REPO = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class Job:
    """One run's state. Times are Unix seconds; ``done`` of ``total`` counts the current stage's steps."""

    state: JobState
    stage: str = ""
    done: int = 0
    total: int = 0
    error: str | None = None
    created: float = 0.0
    started: float | None = None
    finished: float | None = None
    pid: int | None = None
    # What the user should know of this run's input or output: the session's load warnings (its rig, its
    # detections) and, once it finished, the warning that someone stands beyond the capture space's wall.
    warnings: tuple[str, ...] = ()

    @property
    def active(self) -> bool:
        return self.state in ACTIVE


def read_job(path: Path) -> Job | None:
    """The job in ``path``, or None when there is none (or it is unreadable, e.g. from an older version)."""
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
        return Job(**{**doc, "warnings": tuple(doc.get("warnings", ()))})
    except (FileNotFoundError, json.JSONDecodeError, TypeError, UnicodeDecodeError):
        return None


def write_job(path: Path, job: Job) -> None:
    write_text(path, json.dumps(asdict(job)))


def _worker_alive(pid: int | None) -> bool:
    """Whether ``pid`` is a running ``app.worker`` (not merely some process that reused the number)."""
    if not pid:
        return False
    try:
        cmdline = Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return False
    return b"app.worker" in cmdline


def remove_stale_runs(session_dir: Path) -> list[str]:
    """Remove the run folders of workers that died without cleaning up (killed, a crash, a power cut).

    A worker runs into ``.results.run-<pid>-<hex>`` and the results writer stages inside a sibling of that,
    ``..results.run-<pid>-<hex>.tmp-<pid>-<hex>``; a worker killed hard leaves both. One whose pid is not a
    running worker is stale. Returns the names removed.
    """
    removed = []
    prefixes = (f".{RESULTS}.run-", f"..{RESULTS}.run-")
    with contextlib.suppress(FileNotFoundError):
        for entry in session_dir.iterdir():
            prefix = next((p for p in prefixes if entry.name.startswith(p)), None)
            if prefix is None:
                continue
            pid = entry.name[len(prefix) :].split("-", 1)[0]
            if pid.isdigit() and (int(pid) == os.getpid() or _worker_alive(int(pid))):
                continue
            if entry.is_dir() and not entry.is_symlink():
                shutil.rmtree(entry, ignore_errors=True)
            else:
                with contextlib.suppress(FileNotFoundError):
                    entry.unlink()
            removed.append(entry.name)
    return removed


@dataclass(frozen=True)
class ClusterSettings:
    """Where runs send their per-frame work (``Settings.run_workers`` and the two after it)."""

    workers: int = 0
    scheduler: str | None = None
    chunk_frames: int = 64


class JobRunner:
    """Starts, watches and cancels runs; one per app.

    With ``cluster.workers`` set, the first run starts a local Dask cluster that lives as long as the app,
    and every run (each session's worker process) is a client of it: runs of several sessions queue on
    the same workers instead of each starting its own."""

    def __init__(
        self,
        workspace: Workspace,
        *,
        runner: str,
        on_end: Callable[[str], None] | None = None,
        cluster: ClusterSettings | None = None,
    ) -> None:
        self.workspace = workspace
        self.runner = runner
        self.on_end = on_end  # called with the session's name when a run ended, however it ended
        self.cluster = cluster or ClusterSettings()
        self._lock = threading.Lock()
        self._procs: dict[str, subprocess.Popen] = {}
        self._local_cluster: Any = None
        # How the server asked a run to end ("cancelled" or "interrupted"), so that a worker that died of the
        # signal before it could say so itself (still starting up) ends that way, not as "failed".
        self._ending: dict[str, JobState] = {}

    def _cluster_args(self) -> list[str]:
        """The worker's arguments that send its run to the cluster (called under the lock)."""
        address = self.cluster.scheduler
        if self.cluster.workers and address is None:
            if self._local_cluster is None:
                from voxeltrack.executor import local_cluster

                self._local_cluster = local_cluster(self.cluster.workers)
            address = self._local_cluster.scheduler_address
        if address is None:
            return []
        return ["--scheduler", address, "--chunk-frames", str(self.cluster.chunk_frames)]

    def status(self, name: str) -> Job | None:
        return read_job(self.workspace.job_file(name))

    def recover(self) -> list[str]:
        """Mark the active runs left by a server that is gone as interrupted; returns their sessions.

        A worker of the old server that still runs is stopped first: nobody would watch it.
        """
        found = []
        for name in self.workspace.names():
            path = self.workspace.job_file(name)
            job = read_job(path)
            if name in self._procs:
                continue
            if job is None or not job.active:
                remove_stale_runs(path.parent)
                continue
            if _worker_alive(job.pid):
                with contextlib.suppress(ProcessLookupError):
                    os.kill(job.pid, signal.SIGTERM)  # type: ignore[arg-type]
            write_job(
                path,
                replace(job, state="interrupted", finished=time.time(), error=_INTERRUPTED),
            )
            remove_stale_runs(path.parent)  # a worker still alive (just signalled) cleans up its own
            found.append(name)
        return found

    def start(self, name: str) -> Job:
        """Start a run of session ``name``; Conflict when one is already active."""
        session_dir = self.workspace.path(name)
        path = self.workspace.job_file(name)
        with self._lock:
            current = read_job(path)
            if name in self._procs or (current is not None and current.active):
                raise Conflict(f"session {name!r} already has a run in progress: cancel it or wait for it")
            now = time.time()
            write_job(path, Job(state="queued", created=now))
            log = open(session_dir / LOG_FILE, "wb")  # noqa: SIM115 (the child owns it; closed below)
            env = dict(os.environ)
            env["PYTHONPATH"] = os.pathsep.join(p for p in (str(_REPO), env.get("PYTHONPATH", "")) if p)
            try:
                args = ["-m", "app.worker", "--runner", self.runner, *self._cluster_args(), str(session_dir)]
                proc = subprocess.Popen(
                    [sys.executable, *args],
                    stdout=log,
                    stderr=subprocess.STDOUT,
                    stdin=subprocess.DEVNULL,
                    env=env,
                    # Its own process group: a Ctrl-C meant for the server must not hit the worker mid-write.
                    start_new_session=True,
                )
            finally:
                log.close()
            self._procs[name] = proc
            job = Job(state="queued", created=now, pid=proc.pid)
            write_job(path, job)
        threading.Thread(target=self._watch, args=(name, proc), daemon=True, name=f"job-{name}").start()
        return job

    def _watch(self, name: str, proc: subprocess.Popen) -> None:
        """Wait for the worker; a worker that died without saying how it ended (killed, crashed) failed."""
        code = proc.wait()
        with self._lock:
            self._procs.pop(name, None)
            asked = self._ending.pop(name, None)
            self.workspace.forget(name)
            try:
                path = self.workspace.job_file(name)
            except NotFound:  # the session was deleted during the run
                return
            job = read_job(path)
            if job is not None and job.active:
                if asked == "cancelled":
                    job = replace(job, state="cancelled", finished=time.time(), error=None)
                elif asked == "interrupted":
                    job = replace(job, state="interrupted", finished=time.time(), error=_INTERRUPTED)
                else:
                    error = _last_line(path.parent / LOG_FILE) or f"the run stopped with exit code {code}"
                    error = self.workspace.public(error)
                    job = replace(job, state="failed", finished=time.time(), error=error)
                write_job(path, job)
        if self.on_end is not None:
            self.on_end(name)

    def cancel(self, name: str) -> Job:
        """Stop the active run of ``name`` (Conflict when there is none); returns the job once it ended."""
        path = self.workspace.job_file(name)
        with self._lock:
            proc = self._procs.get(name)
            job = read_job(path)
            if proc is None or job is None or not job.active:
                raise Conflict(f"session {name!r} has no run in progress")
            self._ending[name] = "cancelled"
        _stop(proc)
        with self._lock:
            job = read_job(path) or job
            if job.active:  # the watcher has not written it yet; a run that finished first stays finished
                job = replace(job, state="cancelled", finished=time.time(), error=None)
                write_job(path, job)
        return job

    def shutdown(self) -> None:
        """Stop every run (the server is going away): they end as interrupted and can be rerun; then the
        local cluster, if the app started one."""
        try:
            self._stop_runs()
        finally:
            with self._lock:
                cluster, self._local_cluster = self._local_cluster, None
            if cluster is not None:
                cluster.close()

    def _stop_runs(self) -> None:
        with self._lock:
            procs = dict(self._procs)
            self._ending.update({name: "interrupted" for name in procs})
        for name, proc in procs.items():
            _stop(proc)
            with contextlib.suppress(NotFound):
                path = self.workspace.job_file(name)
                job = read_job(path)
                if job is not None and job.state in ("cancelled", *ACTIVE):
                    write_job(
                        path,
                        replace(
                            job,
                            state="interrupted",
                            finished=time.time(),
                            error=_INTERRUPTED,
                        ),
                    )


def _stop(proc: subprocess.Popen) -> None:
    """Ask a worker to stop (SIGTERM: it stops at its next check and cleans up); kill it when it has not
    after ``CANCEL_GRACE_S``. Returns once it has exited."""
    with contextlib.suppress(ProcessLookupError):
        proc.send_signal(signal.SIGTERM)
    try:
        proc.wait(timeout=CANCEL_GRACE_S)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def _last_line(path: Path) -> str | None:
    try:
        lines = [ln.strip() for ln in path.read_text(encoding="utf-8", errors="replace").splitlines()]
    except FileNotFoundError:
        return None
    lines = [ln for ln in lines if ln]
    return lines[-1][:500] if lines else None

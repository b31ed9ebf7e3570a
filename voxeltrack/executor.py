"""Where per-frame work runs: in this process (the default), on a local Dask cluster, or on an existing one.

A run hands its executor a function and a list of tasks (chunks of frames, ``chunks.py``) and gets the
results back in task order, whatever order they finished in. Nothing here knows what a task computes.

Dask (``distributed``) does the scheduling, the transfers and the fault handling: a task whose worker dies is
run again on another (the scheduler's own rule), and since results are taken by task position, a rerun
cannot deliver a chunk twice. At most ``window`` tasks are submitted ahead of the first one not yet
delivered, so the results held back while an earlier chunk is still running stay bounded (``window``
chunks). A run that stops early (cancelled, a failure, the caller gave up) cancels its outstanding tasks.
"""

from __future__ import annotations

import contextlib
import logging
import uuid
from collections.abc import Callable, Generator, Iterator, Sequence
from dataclasses import dataclass
from typing import Any, Protocol, TypeVar

from .errors import VoxelTrackError

T = TypeVar("T")
R = TypeVar("R")

# How long a wait for results lasts before ``should_stop`` is polled again (s).
_POLL_S = 0.2


class Cancelled(Exception):
    """The run was asked to stop; nothing was published."""


class SchedulerError(VoxelTrackError):
    """A Dask scheduler that cannot be reached or used, named by its address (kept as written: an address is
    not a file path)."""

    def __init__(self, address: str, problem: str) -> None:
        super().__init__(address, problem)
        self.address = address
        self.args = (f"{address}: {self.problem}",)

    def __str__(self) -> str:
        return f"{self.address}: {self.problem}"

    def __reduce__(self):
        return (type(self), (self.address, self.problem))


@dataclass(frozen=True)
class ExecutorConfig:
    """``workers`` > 0 starts a local cluster of that many worker processes (``threads_per_worker`` each) for
    the run; ``scheduler`` (``tcp://host:port``) uses an existing cluster instead; neither runs in this
    process. ``chunk_frames``: frames per task (docs/distributed.md has the measurement behind the default).
    ``threads_per_worker`` is also each worker's torch thread count. ``connect_timeout_s``: how long to try
    to reach ``scheduler``."""

    workers: int = 0
    scheduler: str | None = None
    chunk_frames: int = 64
    threads_per_worker: int = 1
    connect_timeout_s: float = 10.0

    def __post_init__(self) -> None:
        if self.workers < 0:
            raise ValueError(f"workers must be >= 0, got {self.workers}")
        if self.workers and self.scheduler:
            raise ValueError("give workers (a local cluster) or scheduler (an existing one), not both")
        if self.chunk_frames < 1:
            raise ValueError(f"chunk_frames must be >= 1, got {self.chunk_frames}")
        if self.threads_per_worker < 1:
            raise ValueError(f"threads_per_worker must be >= 1, got {self.threads_per_worker}")

    @property
    def in_process(self) -> bool:
        return not self.workers and not self.scheduler

    def describe(self) -> dict[str, Any]:
        """JSON-able, for a run's metadata."""
        if self.in_process:
            return {"where": "in-process"}
        where = self.scheduler or f"local cluster of {self.workers} workers"
        return {"where": where, "chunk_frames": self.chunk_frames, "threads_per_worker": self.threads_per_worker}


class Executor(Protocol):
    in_process: bool

    def map_ordered(
        self,
        fn: Callable[[T], R],
        tasks: Sequence[T],
        *,
        should_stop: Callable[[], bool] | None = None,
        name: str = "",
    ) -> Generator[R, None, None]:
        """``fn(task)`` for every task, yielded in task order; raises ``Cancelled`` when ``should_stop()``."""
        ...


class InProcess:
    """Runs each task here, when its result is asked for."""

    in_process = True

    def map_ordered(
        self,
        fn: Callable[[T], R],
        tasks: Sequence[T],
        *,
        should_stop: Callable[[], bool] | None = None,
        name: str = "",
    ) -> Generator[R, None, None]:
        for task in tasks:
            if should_stop is not None and should_stop():
                raise Cancelled(f"run of {name or 'tasks'} cancelled")
            yield fn(task)


class DaskExecutor:
    """Runs tasks on the cluster of ``client`` (a ``distributed.Client``)."""

    in_process = False

    def __init__(self, client: Any, *, window: int | None = None) -> None:
        self.client = client
        self._window = window

    @property
    def window(self) -> int:
        """Tasks in flight at most: enough to keep every worker thread busy while finished chunks wait."""
        if self._window is not None:
            return self._window
        threads = sum(self.client.nthreads().values()) or 1
        return max(4, 2 * threads)

    def map_ordered(
        self,
        fn: Callable[[T], R],
        tasks: Sequence[T],
        *,
        should_stop: Callable[[], bool] | None = None,
        name: str = "",
    ) -> Generator[R, None, None]:
        from distributed import KilledWorker, wait

        run = f"voxeltrack-{name or 'run'}-{uuid.uuid4().hex[:8]}"
        pending: dict[int, Any] = {}  # task position -> future
        done: dict[int, R] = {}  # finished out of order, waiting for an earlier one
        following = 0  # the next task to deliver
        submitted = 0
        window = self.window
        try:
            while following < len(tasks):
                # Tasks killed with their worker are rerun by the scheduler; an error raised by a task is not
                # retried (bad input stays bad).
                for i in range(submitted, min(len(tasks), following + window)):
                    pending[i] = self.client.submit(fn, tasks[i], key=f"{run}-chunk-{i}", pure=False)
                submitted = max(submitted, min(len(tasks), following + window))
                while following not in done:
                    if should_stop is not None and should_stop():
                        raise Cancelled(f"run of {name or 'tasks'} cancelled")
                    try:
                        finished = wait(list(pending.values()), timeout=_POLL_S, return_when="FIRST_COMPLETED").done
                    except TimeoutError:  # nothing finished yet: poll should_stop again
                        continue
                    for i in [i for i, f in pending.items() if f in finished]:
                        future = pending.pop(i)
                        try:
                            done[i] = future.result()  # re-raises a task's error here
                        except KilledWorker as e:  # the scheduler gave up on it: it took down worker after worker
                            address = str(self.client.scheduler.address)
                            raise SchedulerError(
                                address, f"task {i} of {name or 'the run'} lost its workers ({e})"
                            ) from e
                        future.release()
                result = done.pop(following)
                following += 1
                yield result
        finally:
            if pending:
                self.client.cancel(list(pending.values()))


@contextlib.contextmanager
def open_executor(config: ExecutorConfig) -> Iterator[Executor]:
    """The executor ``config`` names, with its cluster started or connected, closed again on leaving.

    An unreachable scheduler raises ``SchedulerError`` naming its address, before anything is computed."""
    if config.in_process:
        yield InProcess()
        return
    from distributed import Client

    if config.scheduler:
        try:
            client = Client(config.scheduler, timeout=config.connect_timeout_s)
        except (OSError, TimeoutError, ValueError) as e:
            reason = " ".join(str(e).split()) or type(e).__name__
            raise SchedulerError(config.scheduler, f"cannot reach the Dask scheduler ({reason})") from None
        with client:
            yield DaskExecutor(client)
        return
    with local_cluster(config.workers, config.threads_per_worker) as cluster, Client(cluster) as client:
        yield DaskExecutor(client)


def local_cluster(workers: int, threads_per_worker: int = 1) -> Any:
    """A ``distributed.LocalCluster`` of ``workers`` processes on this machine, listening on loopback only."""
    from distributed import LocalCluster

    return LocalCluster(
        n_workers=workers,
        threads_per_worker=threads_per_worker,
        processes=True,
        host="127.0.0.1",
        dashboard_address=None,
        # No dashboard, but the scheduler's HTTP endpoints on a free port: its default one may be taken.
        scheduler_kwargs={"dashboard_address": "127.0.0.1:0"},
        silence_logs=logging.ERROR,  # the nanny's shutdown chatter is not a run's news
    )

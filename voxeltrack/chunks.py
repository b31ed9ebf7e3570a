"""Per-frame work in chunks of frames: what a task carries, and what a worker keeps between tasks.

A ``ChunkTask`` is one run's ``ChunkJob`` (cameras, capture space, settings: small) and a range of frames,
with the detections of those frames only, or the paths of the session's videos / image files, decoded on the
worker (``io.video``'s alignment rule: frame i is the i-th decoded frame, so a chunk that starts at frame k
seeks to k and reads on; ``VideoReader`` refuses a seek that does not land on k). Nothing of a whole session
travels with each task. A worker process builds a ``WorkerState`` (the 3D weights, the front end, the rig's
tables) the first time it meets a job and reuses it for every later chunk of it. What comes back is
``ChunkResult``: the frames' ``FrameEstimate`` (poses, scores, peaks, voxels, occlusion, appearance),
never heatmaps or volumes.

Videos and image files are read by path, so workers on other machines need the session folder at the same
path (a shared file system); detections travel inside the tasks.
"""

from __future__ import annotations

import hashlib
import time
from collections import OrderedDict
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path

import torch

from .camera import Camera
from .estimate import PoseEstimator, Rig
from .frontend2d.frontend import FrontEnd
from .io.detections import Detections
from .io.session import Session
from .pipeline import (
    FrameInput,
    PipelineConfig,
    detection_heatmaps,
    estimate_frame,
    frontend_heatmaps,
    load_estimator,
    session_sources,
)
from .serial import FrameEstimate
from .volume import Space

# Jobs a worker keeps the state of; older ones are dropped (a worker may serve several sessions' runs).
_KEEP_JOBS = 4


@dataclass(frozen=True)
class ChunkJob:
    """What every chunk of one run shares. ``key`` names the run's worker state (cameras, space, settings and
    front end: equal keys, equal state). World mm; cameras in the session's order."""

    key: str
    cameras: tuple[Camera, ...]
    space: Space
    config: PipelineConfig
    frontend_factory: Callable[[], FrontEnd] | None  # None: the frames come from detections
    sources: dict[str, Path] = field(default_factory=dict)  # camera -> video file / image folder
    threads: int = 1  # torch threads on a worker


@dataclass(frozen=True)
class ChunkTask:
    job: ChunkJob
    frames: range
    detections: dict[str, Detections] | None  # only these frames' entries; None: decode ``job.sources``


@dataclass(frozen=True)
class ChunkResult:
    """A chunk's estimates in frame order, the worker's compute time for them (s) and who computed them."""

    estimates: tuple[FrameEstimate, ...]
    compute_s: float
    worker: str

    def __iter__(self) -> Iterator[FrameEstimate]:
        return iter(self.estimates)


@dataclass
class WorkerState:
    """What a process keeps for a job: the estimator (3D weights), the front end and one rig per heatmap size."""

    estimator: PoseEstimator
    frontend: FrontEnd | None
    rigs: dict[tuple[int, int], Rig] = field(default_factory=dict)

    def rig(self, job: ChunkJob, heatmap_size: tuple[int, int]) -> Rig:
        if heatmap_size not in self.rigs:
            self.rigs[heatmap_size] = self.estimator.rig(job.cameras, job.space, heatmap_size)
        return self.rigs[heatmap_size]


def job_of(
    session: Session, config: PipelineConfig, frontend_factory: Callable[[], FrontEnd], *, threads: int
) -> ChunkJob:
    from_frames = session.detections is None
    job = ChunkJob(
        key="",
        cameras=session.cameras,
        space=session.space,
        config=config,
        frontend_factory=frontend_factory if from_frames else None,
        sources=session_sources(session) if from_frames else {},
        threads=threads,
    )
    # repr covers every field (dataclasses, arrays' values, paths, the factory's qualified name).
    return replace(job, key=hashlib.sha1(repr(job).encode()).hexdigest())


def chunk_tasks(job: ChunkJob, session: Session, chunk_frames: int) -> list[ChunkTask]:
    """The session's frames in consecutive chunks of ``chunk_frames`` (the last one shorter)."""
    tasks = []
    for start in range(0, session.num_frames, chunk_frames):
        frames = range(start, min(start + chunk_frames, session.num_frames))
        detections = None
        if session.detections is not None:
            detections = {
                name: replace(det, frames={f: det.frames[f] for f in frames if f in det.frames})
                for name, det in session.detections.items()
            }
        tasks.append(ChunkTask(job, frames, detections))
    return tasks


def frame_inputs(task: ChunkTask, state: WorkerState) -> Iterator[FrameInput]:
    if task.detections is not None:
        return detection_heatmaps(task.job.cameras, task.detections, task.frames)
    assert state.frontend is not None
    return frontend_heatmaps(task.job.sources, task.job.cameras, state.frontend, task.frames)


def iter_chunk(task: ChunkTask, state: WorkerState) -> Iterator[FrameEstimate]:
    """The chunk's estimates, one frame at a time."""
    for item in frame_inputs(task, state):
        rig = state.rig(task.job, (item.heatmaps.shape[-1], item.heatmaps.shape[-2]))
        yield estimate_frame(state.estimator, rig, item, task.job.config)


def local_state(config: PipelineConfig, frontend: FrontEnd | None) -> WorkerState:
    """A state for a run in this process, with the caller's front end."""
    return WorkerState(load_estimator(config), frontend)


_STATES: OrderedDict[str, WorkerState] = OrderedDict()
_BUILT: dict[str, int] = {}  # job key -> states built for it in this process (1, unless dropped and rebuilt)


def states_built() -> dict[str, int]:
    """Job key -> how many times this process built its state (weights loaded, front end made)."""
    return dict(_BUILT)


def worker_state(job: ChunkJob) -> WorkerState:
    """This process's state for ``job``, built on first use (weights loaded, front end made)."""
    state = _STATES.get(job.key)
    if state is None:
        torch.set_num_threads(job.threads)
        frontend = job.frontend_factory() if job.frontend_factory is not None else None
        state = WorkerState(load_estimator(job.config), frontend)
        _STATES[job.key] = state
        _BUILT[job.key] = _BUILT.get(job.key, 0) + 1
        while len(_STATES) > _KEEP_JOBS:
            _STATES.popitem(last=False)
    _STATES.move_to_end(job.key)
    return state


def estimate_chunk(task: ChunkTask) -> ChunkResult:
    """A cluster task: one chunk on whichever worker runs it."""
    import os
    import socket

    state = worker_state(task.job)
    start = time.perf_counter()
    estimates = tuple(iter_chunk(task, state))
    return ChunkResult(estimates, time.perf_counter() - start, f"{socket.gethostname()}:{os.getpid()}")

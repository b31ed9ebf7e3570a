"""The app's settings, in one place: where sessions live, where the servers listen, what uploads may weigh."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class Settings:
    """Everything the app is configured by. Sizes in bytes.

    ``sessions_dir`` holds one folder per session (the session folder of the interchange formats, plus the
    app's own ``results/``, ``edits.jsonl`` and ``.job.json``); uploads are unpacked into a temporary folder
    inside it and renamed into place, so nothing is ever written outside it.
    """

    sessions_dir: Path = Path("sessions")
    host: str = "127.0.0.1"
    port: int = 8000
    # The 3D scene's websocket server. viser moves to the next free port when this one is taken; the app reads
    # the port it got back. ``None`` runs no scene server (API tests).
    viser_port: int | None = 8080
    max_upload_bytes: int = 2 * 1024**3  # one request's body
    max_unpacked_bytes: int = 8 * 1024**3  # an archive's content once unpacked: stops zip bombs
    max_upload_files: int = 20_000  # members of an archive, or parts of a multipart upload
    # The function a run calls, "module:function" with run_session's signature. Configurable so a test can
    # run a deliberately slow stand-in to exercise cancelling; the server always runs the real pipeline.
    runner: str = "voxeltrack.pipeline:run_session"
    # A client's scene shows at most this many voxels of a frame (the highest ones): the rest is sent as
    # nothing, which keeps scrubbing smooth on big volumes.
    scene_max_voxels: int = 60_000
    # Where a run's per-frame work goes (``voxeltrack.executor``): ``run_workers`` > 0 starts one local Dask
    # cluster of that many processes with the app, which every session's run shares (runs queue on it);
    # ``run_scheduler`` (tcp://HOST:PORT) uses an existing cluster instead; neither runs it in the job's own
    # process. ``run_chunk_frames``: frames per cluster task.
    run_workers: int = 0
    run_scheduler: str | None = None
    run_chunk_frames: int = 64

    def __post_init__(self) -> None:
        object.__setattr__(self, "sessions_dir", Path(self.sessions_dir))
        if self.run_workers and self.run_scheduler:
            raise ValueError("give run_workers (a local cluster) or run_scheduler (an existing one), not both")

"""The app's settings, in one place: where sessions live, where the servers listen, what uploads may weigh."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

from .security import LOCAL_HOSTS, TOKEN_ENV, new_token


def _default_token() -> str:
    return os.environ.get(TOKEN_ENV) or new_token()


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
    # What all sessions together may take on disk: an upload that would pass it is refused (413).
    max_sessions_bytes: int = 64 * 1024**3
    # What an uploaded session may ask for: the frames its detections name, and its capture space (mm).
    max_frames: int = 1_000_000
    max_space_mm: float = 100_000.0
    # Every API call and the viewer's websocket need this token (security.py): VOXELTRACK_TOKEN, else a
    # fresh one per start. Requests must name one of ``allowed_hosts`` in their Host header; the bind
    # address is allowed as well.
    token: str = field(default_factory=_default_token)
    allowed_hosts: tuple[str, ...] = LOCAL_HOSTS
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
        if not self.token:
            raise ValueError(f"the app's token must not be empty (set {TOKEN_ENV} to a secret, or leave it unset)")
        hosts = tuple(h.lower() for h in self.allowed_hosts)
        if self.host not in ("0.0.0.0", "::", "") and self.host.lower() not in hosts:
            hosts += (self.host.lower(),)
        object.__setattr__(self, "allowed_hosts", hosts)
        if self.run_workers and self.run_scheduler:
            raise ValueError("give run_workers (a local cluster) or run_scheduler (an existing one), not both")

    @property
    def url(self) -> str:
        """Where a browser opens the app, token included."""
        host = "127.0.0.1" if self.host in ("0.0.0.0", "::", "") else self.host
        host = f"[{host}]" if ":" in host else host
        return f"http://{host}:{self.port}/?token={self.token}"

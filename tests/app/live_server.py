"""A real server (uvicorn and viser, in threads of the test process) for end-to-end tests and the benchmark."""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import uvicorn

from app.main import create_app
from app.settings import Settings


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextmanager
def live_server(sessions_dir: Path, **settings) -> Iterator[tuple[str, object]]:
    """``(base_url, app_state)`` of a running app with its 3D scene, stopped on exit."""
    port = free_port()
    settings.setdefault("viser_port", free_port())
    app = create_app(Settings(sessions_dir=sessions_dir, port=port, **settings))
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 30
    while not server.started:
        if time.monotonic() > deadline or not thread.is_alive():
            raise RuntimeError("the app did not start")
        time.sleep(0.05)
    try:
        yield f"http://127.0.0.1:{port}", app.state.voxeltrack
    finally:
        server.should_exit = True
        thread.join(timeout=15)

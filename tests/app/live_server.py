"""A real server (uvicorn and viser, in threads of the test process) for the end-to-end tests."""

from __future__ import annotations

import socket
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

from app.main import serving
from app.settings import Settings


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextmanager
def live_server(sessions_dir: Path, **settings) -> Iterator[tuple[str, object]]:
    """``(base_url, app_state)`` of a running app with its 3D scene, stopped on exit; the token is
    ``state.settings.token`` (open the page as ``base_url + "/?token=" + token``)."""
    settings.setdefault("viser_port", free_port())
    with serving(Settings(sessions_dir=sessions_dir, port=free_port(), **settings)) as running:
        yield running


def wait_until(predicate: Callable[[], object], *, what: str, timeout: float = 30.0):
    """``predicate()``'s first truthy value, polled every 0.1 s; an AssertionError naming ``what`` after
    ``timeout`` seconds."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.1)
    raise AssertionError(f"timed out waiting for {what}")

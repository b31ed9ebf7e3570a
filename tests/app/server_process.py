"""The app as a process of its own (``python -m tests.app.server_process SESSIONS PORT RUNNER``), with the
token from VOXELTRACK_TOKEN: what the durability test kills with SIGKILL."""

from __future__ import annotations

import sys
from pathlib import Path

import uvicorn

from app.main import create_app
from app.settings import Settings


def main(argv: list[str]) -> None:
    sessions, port, runner = argv
    settings = Settings(sessions_dir=Path(sessions), port=int(port), viser_port=None, runner=runner)
    uvicorn.run(create_app(settings), host="127.0.0.1", port=int(port), log_level="warning")


if __name__ == "__main__":
    main(sys.argv[1:])

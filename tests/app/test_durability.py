"""A hard crash mid-run: the server and its worker killed together (SIGKILL), then a restart."""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import httpx

from app.synthetic_session import write_results

from .conftest import TOKEN, zip_folder
from .live_server import free_port, wait_until

STALLING = "tests.app.runners:stalling"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
REPO = Path(__file__).resolve().parents[2]


@contextmanager
def server_process(sessions: Path) -> Iterator[tuple[str, subprocess.Popen]]:
    port = free_port()
    env = {**os.environ, "VOXELTRACK_TOKEN": TOKEN, "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen(
        [sys.executable, "-m", "tests.app.server_process", str(sessions), str(port), STALLING], cwd=REPO, env=env
    )
    base = f"http://127.0.0.1:{port}"
    try:
        wait_until(lambda: _up(base), what="the server to start", timeout=60)
        yield base, proc
    finally:
        if proc.poll() is None:
            proc.terminate()
            proc.wait(timeout=30)


def _up(base: str) -> bool:
    try:
        return httpx.get(f"{base}/healthz", timeout=2).status_code == 200
    except httpx.TransportError:
        return False


def _digests(folder: Path) -> dict[str, str]:
    return {
        str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest() for p in folder.rglob("*") if p.is_file()
    }


def test_kill_9_mid_run_loses_nothing_and_leaves_nothing(tmp_path: Path, session_folder: Path, scene):
    sessions = tmp_path / "sessions"
    demo = sessions / "demo"
    with server_process(sessions) as (base, server):
        r = httpx.post(
            f"{base}/api/sessions?name=demo",
            content=zip_folder(session_folder),
            headers={**AUTH, "content-type": "application/zip"},
        )
        assert r.status_code == 201, r.text
        write_results(demo / "results", scene, session="demo", voxels=200)  # an earlier run's results
        track = httpx.get(f"{base}/api/sessions/demo/tracks", headers=AUTH).json()[0]["id"]
        edit = {"op": "relabel", "track_id": track, "new_id": 77}
        assert httpx.post(f"{base}/api/sessions/demo/edits", json=edit, headers=AUTH).status_code == 200
        results, journal = _digests(demo / "results"), (demo / "edits.jsonl").read_bytes()
        tracks_before = httpx.get(f"{base}/api/sessions/demo/tracks", headers=AUTH).json()

        assert httpx.post(f"{base}/api/sessions/demo/run", headers=AUTH).status_code == 202
        job = wait_until(
            lambda: (j := json.loads((demo / ".job.json").read_text()))["state"] == "running" and j["done"] > 0 and j,
            what="the run to be under way",
        )
        staged = [p.name for p in demo.iterdir() if ".results.run-" in p.name]
        assert len(staged) == 2, staged  # the worker's run folder and the writer's staging folder
        os.kill(server.pid, signal.SIGKILL)
        os.kill(job["pid"], signal.SIGKILL)
        server.wait(timeout=10)
        wait_until(lambda: not Path(f"/proc/{job['pid']}").exists(), what="the worker to die")

    with server_process(sessions) as (base, _server):
        after = httpx.get(f"{base}/api/sessions/demo/run", headers=AUTH).json()
        assert after["state"] == "interrupted" and "server stopped" in after["error"]
        assert _digests(demo / "results") == results
        assert (demo / "edits.jsonl").read_bytes() == journal
        assert httpx.get(f"{base}/api/sessions/demo/tracks", headers=AUTH).json() == tracks_before
        assert [p.name for p in demo.iterdir() if ".results." in p.name] == []
        assert list((sessions / ".incoming").iterdir()) == []
        assert httpx.post(f"{base}/api/sessions/demo/run", headers=AUTH).status_code == 202  # it can run again
        assert httpx.post(f"{base}/api/sessions/demo/run/cancel", headers=AUTH).json()["state"] == "cancelled"

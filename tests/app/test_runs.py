"""Runs API: a run goes queued -> running -> done in a worker process, reports progress as server-sent
events, refuses a second run, cancels, fails with the one-line reason, and survives a server restart as
interrupted."""

from __future__ import annotations

import json
import subprocess
import sys
import time

import pytest

from app import jobs
from app.jobs import Job, _worker_alive, read_job, write_job
from app.synthetic_session import make_walking_scene, write_session

from .conftest import make_client, zip_folder

QUICK = "tests.app.runners:quick"
SLOW = "tests.app.runners:slow"
BROKEN = "tests.app.runners:broken"
WALLED = "tests.app.runners:walled"


def _upload(client, folder, name="demo"):
    r = client.post(
        f"/api/sessions?name={name}", content=zip_folder(folder), headers={"content-type": "application/zip"}
    )
    assert r.status_code == 201, r.text


def _wait(client, name="demo", *, until=("done", "failed", "cancelled", "interrupted"), timeout=60.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        job = client.get(f"/api/sessions/{name}/run").json()
        if job["state"] in until:
            return job
        time.sleep(0.1)
    raise AssertionError(f"run still {job['state']} after {timeout} s")


def _events(client, name="demo") -> list[dict]:
    out = []
    with client.stream("GET", f"/api/sessions/{name}/run/events") as r:
        assert r.headers["content-type"].startswith("text/event-stream")
        for line in r.iter_lines():
            if line.startswith("data: "):
                out.append(json.loads(line[6:]))
    return out


def test_run_streams_progress_and_ends_done_with_results(sessions_dir, session_folder):
    with make_client(sessions_dir, runner=QUICK) as client:
        _upload(client, session_folder)
        r = client.post("/api/sessions/demo/run")
        assert r.status_code == 202 and r.json()["state"] == "queued" and r.json()["pid"] > 0
        events = _events(client)
        states = [e["state"] for e in events]
        assert states[-1] == "done", events
        assert states.index("done") == len(states) - 1  # the stream closes after the last state
        job = client.get("/api/sessions/demo/run").json()
        assert job["started"] >= job["created"] and job["finished"] >= job["started"] and job["error"] is None
        assert (sessions_dir / "demo" / "results" / "tracks.json").is_file()
        assert client.get("/api/sessions/demo").json()["has_results"] is True
        assert len(client.get("/api/sessions/demo/tracks").json()) == 2


def test_a_run_that_sees_someone_beyond_the_wall_says_so_in_its_job(sessions_dir, tmp_path):
    # Eight frames: the warning needs a peak at the wall in five of them at least.
    folder = write_session(tmp_path / "upload" / "demo", make_walking_scene(views=3, people=2, frames=8))
    with make_client(sessions_dir, runner=WALLED) as client:
        _upload(client, folder)
        client.post("/api/sessions/demo/run")
        job = _wait(client)
        assert job["state"] == "done", job
        wall = [w for w in job["warnings"] if "capture space's wall" in w]
        assert len(wall) == 1 and "in 8 of 8 frames" in wall[0] and "space x =" in wall[0], job["warnings"]
        # The same session run by a runner that records no one there: no such warning, and none left over.
    with make_client(sessions_dir, runner=QUICK) as client:
        client.post("/api/sessions/demo/run")
        job = _wait(client)
        assert job["state"] == "done" and not any("wall" in w for w in job["warnings"]), job


def test_second_run_of_a_session_is_refused_while_one_runs(sessions_dir, session_folder):
    with make_client(sessions_dir, runner=SLOW) as client:
        _upload(client, session_folder)
        assert client.post("/api/sessions/demo/run").status_code == 202
        r = client.post("/api/sessions/demo/run")
        assert r.status_code == 409 and "already has a run" in r.json()["detail"]
        assert client.delete("/api/sessions/demo").status_code == 409
        assert client.post("/api/sessions/demo/run/cancel").status_code == 200


def test_cancel_stops_the_worker_and_keeps_no_results(sessions_dir, session_folder):
    with make_client(sessions_dir, runner=SLOW) as client:
        _upload(client, session_folder)
        pid = client.post("/api/sessions/demo/run").json()["pid"]
        _wait(client, until=("running",))
        t0 = time.monotonic()
        r = client.post("/api/sessions/demo/run/cancel")
        assert r.status_code == 200 and r.json()["state"] == "cancelled", r.text
        assert time.monotonic() - t0 < 5.0
        assert not _worker_alive(pid)
        assert not (sessions_dir / "demo" / "results").exists()
        assert client.post("/api/sessions/demo/run/cancel").status_code == 409
        assert client.get("/api/sessions").status_code == 200


def test_failed_run_reports_the_one_line_reason(sessions_dir, session_folder):
    with make_client(sessions_dir, runner=BROKEN) as client:
        _upload(client, session_folder)
        client.post("/api/sessions/demo/run")
        job = _wait(client)
        assert job["state"] == "failed"
        assert job["error"].endswith("detections/0.json: frame 2: 'people' must be a list"), job["error"]
        assert "\n" not in job["error"]


def test_restarted_server_shows_the_run_interrupted_and_can_rerun_it(sessions_dir, session_folder):
    with make_client(sessions_dir, runner=QUICK) as client:
        _upload(client, session_folder)
    # A run the last server left "running" (its worker is gone: a pid that is not a worker).
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    write_job(
        sessions_dir / "demo" / ".job.json",
        Job(state="running", created=time.time(), pid=dead.pid, stage="frames"),
    )
    with make_client(sessions_dir, runner=QUICK) as client:
        job = client.get("/api/sessions/demo/run").json()
        assert job["state"] == "interrupted" and "server stopped" in job["error"]
        assert client.post("/api/sessions/demo/run").status_code == 202
        assert _wait(client)["state"] == "done"


def test_server_shutdown_interrupts_its_runs(sessions_dir, session_folder):
    with make_client(sessions_dir, runner=SLOW) as client:
        _upload(client, session_folder)
        client.post("/api/sessions/demo/run")
        _wait(client, until=("running",))
    job = read_job(sessions_dir / "demo" / ".job.json")
    assert job is not None and job.state == "interrupted"


@pytest.mark.slow
def test_real_pipeline_run_publishes_results_the_app_reads(sessions_dir, session_folder, real_pipeline):
    with make_client(sessions_dir, runner=real_pipeline) as client:
        _upload(client, session_folder)
        client.post("/api/sessions/demo/run")
        job = _wait(client, timeout=300)
        assert job["state"] == "done", job
        assert job["stage"] == "frames" and job["done"] == job["total"] == 4
        frame = client.get("/api/sessions/demo/frames/1?voxels=100").json()
        assert frame["voxels"]["total"] > 0 and len(frame["peaks"]) >= 1
        assert all(len(v["joints"]) == 15 for p in frame["people"] for v in p["views"])
        r = client.get("/api/sessions/demo/exports/tracks.json")
        assert r.status_code == 200 and len(r.json()["frames"]) == 4


@pytest.mark.parametrize("ignores_sigterm", [False, True])
def test_stopping_a_worker_asks_first_and_kills_after_the_grace(monkeypatch, ignores_sigterm):
    monkeypatch.setattr(jobs, "CANCEL_GRACE_S", 0.3)
    handler = "signal.SIG_IGN" if ignores_sigterm else "signal.SIG_DFL"
    code = f"import signal, time; signal.signal(signal.SIGTERM, {handler}); print('ready', flush=True); time.sleep(60)"
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE)
    assert proc.stdout is not None and proc.stdout.readline() == b"ready\n"
    start = time.monotonic()
    jobs._stop(proc)
    assert proc.returncode == (-9 if ignores_sigterm else -15)
    assert (time.monotonic() - start >= 0.3) == ignores_sigterm

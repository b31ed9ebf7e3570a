"""Per-frame work on a real local Dask cluster (2 worker processes, 1 thread each, started here): the same
tracks as in this process, with detections and with videos; a worker killed mid-run; an unreachable
scheduler; cancelling; chunk boundaries of a video."""

from __future__ import annotations

import json
import os
import signal
import socket
import threading
import time
from functools import partial
from pathlib import Path

import numpy as np
import pytest

from tests.video_session import GroundTruthFrontEnd, frame_image, write_video_session
from voxeltrack.chunks import states_built
from voxeltrack.demo import write_synthetic_session
from voxeltrack.executor import Cancelled, ExecutorConfig, SchedulerError, local_cluster, open_executor
from voxeltrack.io.session import load_session
from voxeltrack.io.video import open_sources
from voxeltrack.pipeline import run_session

distributed = pytest.importorskip("distributed")

_REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def cluster():
    # The workers are new processes: they import this checkout's code, as the test process does.
    path = os.environ.get("PYTHONPATH", "")
    os.environ["PYTHONPATH"] = os.pathsep.join(p for p in (str(_REPO), path) if p)
    try:
        with (
            local_cluster(2, threads_per_worker=1) as cluster,
            distributed.Client(cluster) as client,
        ):
            yield cluster, client
    finally:
        os.environ["PYTHONPATH"] = path


@pytest.fixture(scope="module")
def detections_session(tmp_path_factory) -> Path:
    return write_synthetic_session(
        tmp_path_factory.mktemp("det") / "s", num_frames=12, num_people=2, num_cameras=3, seed=5
    )


@pytest.fixture(scope="module")
def in_process_tracks(detections_session, tmp_path_factory) -> dict:
    out = tmp_path_factory.mktemp("ref") / "results"
    return json.loads(run_session(load_session(detections_session), out).joinpath("tracks.json").read_text())


def _on(cluster, chunk_frames: int = 4) -> ExecutorConfig:
    return ExecutorConfig(scheduler=cluster[0].scheduler_address, chunk_frames=chunk_frames)


def _assert_same_tracks(a: dict, b: dict) -> None:
    assert [f["frame"] for f in a["frames"]] == [f["frame"] for f in b["frames"]]
    for fa, fb in zip(a["frames"], b["frames"], strict=True):
        assert [p["id"] for p in fa["people"]] == [p["id"] for p in fb["people"]], fa["frame"]
        for pa, pb in zip(fa["people"], fb["people"], strict=True):
            np.testing.assert_allclose(pa["joints"], pb["joints"], atol=1e-2)
            assert pa["score"] == pytest.approx(pb["score"], abs=1e-4)


def _run_tracks(session: Path, out: Path, **kwargs) -> dict:
    path = run_session(load_session(session), out, **kwargs)
    return json.loads((path / "tracks.json").read_text())


def test_cluster_run_on_detections_gives_the_in_process_tracks(
    cluster, detections_session, in_process_tracks, tmp_path
):
    tracks = _run_tracks(detections_session, tmp_path / "r", execution=_on(cluster, chunk_frames=2))
    assert sum(len(f["people"]) for f in tracks["frames"]) > 0
    _assert_same_tracks(tracks, in_process_tracks)
    # 6 chunks, and each worker built its state (weights, front end) at most once for the run.
    built = cluster[1].run(states_built)
    assert sum(sum(b.values()) for b in built.values()) <= 2 and all(v == 1 for b in built.values() for v in b.values())


def test_cluster_run_on_videos_gives_the_in_process_tracks(cluster, tmp_path):
    session = write_video_session(tmp_path / "video", frames=14)
    factory = partial(GroundTruthFrontEnd, session / "ground_truth.npy")
    local = _run_tracks(session, tmp_path / "a", frontend_factory=factory)
    remote = _run_tracks(session, tmp_path / "b", frontend_factory=factory, execution=_on(cluster, chunk_frames=3))
    assert sum(len(f["people"]) for f in local["frames"]) >= 14  # the front end's people were found
    _assert_same_tracks(remote, local)


def test_video_chunks_neither_drop_nor_repeat_a_frame(tmp_path):
    session = write_video_session(tmp_path / "video", frames=40, views=2)
    sources = {p.stem: p for p in sorted((session / "videos").iterdir())}
    with open_sources(sources) as views:
        straight = [images for _, images in views]
    chunked = []
    for start in range(0, 40, 7):  # a fresh reader per chunk, as on a worker; boundaries off the key frames
        with open_sources(sources) as views:
            chunked += [views.read(i) for i in range(start, min(start + 7, 40))]
    assert len(chunked) == len(straight) == 40
    for i, (a, b) in enumerate(zip(straight, chunked, strict=True)):
        assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True)), f"frame {i} differs"
        assert np.abs(a[0].astype(int) - frame_image(i)).mean() < 10  # and it is frame i


def test_an_unreachable_scheduler_is_named_and_previous_results_are_kept(detections_session, tmp_path):
    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        address = f"tcp://127.0.0.1:{s.getsockname()[1]}"
    out = tmp_path / "results"
    out.mkdir()
    (out / "tracks.json").write_text("previous")
    execution = ExecutorConfig(scheduler=address, connect_timeout_s=1.0)
    with pytest.raises(SchedulerError) as error:
        run_session(load_session(detections_session), out, execution=execution)
    message = str(error.value)
    assert message.startswith(f"{address}: cannot reach the Dask scheduler") and "\n" not in message
    assert (out / "tracks.json").read_text() == "previous"


def test_cancelling_a_run_cancels_its_tasks(cluster, detections_session, tmp_path):
    _, client = cluster
    progressed = threading.Event()
    with pytest.raises(Cancelled):
        run_session(
            load_session(detections_session),
            tmp_path / "r",
            execution=_on(cluster, chunk_frames=2),
            progress=lambda *_: progressed.set(),
            should_stop=progressed.is_set,
        )
    assert not (tmp_path / "r").exists()

    def run_tasks(dask_scheduler) -> list[str]:
        return [str(k) for k in dask_scheduler.tasks if "voxeltrack-" in str(k)]

    deadline = time.monotonic() + 10
    while client.run_on_scheduler(run_tasks) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert client.run_on_scheduler(run_tasks) == []


def test_the_app_queues_several_sessions_on_one_cluster(cluster, detections_session, in_process_tracks, tmp_path):
    from tests.app.conftest import make_client, zip_folder

    names = ("first", "second")
    settings = {"runner": "tests.app.runners:pipeline", "run_scheduler": cluster[0].scheduler_address}
    (tmp_path / "sessions").mkdir()
    with make_client(tmp_path / "sessions", run_chunk_frames=6, **settings) as client:
        for name in names:
            body = zip_folder(detections_session)
            r = client.post(f"/api/sessions?name={name}", content=body, headers={"content-type": "application/zip"})
            assert r.status_code == 201, r.text
        for name in names:
            assert client.post(f"/api/sessions/{name}/run").status_code == 202
        for name in names:
            deadline = time.monotonic() + 120
            while (job := client.get(f"/api/sessions/{name}/run").json())["state"] in ("queued", "running"):
                assert time.monotonic() < deadline, job
                time.sleep(0.2)
            assert job["state"] == "done" and job["done"] == job["total"] == 12, job
            _assert_same_tracks(client.get(f"/api/sessions/{name}/exports/tracks.json").json(), in_process_tracks)
            meta = json.loads((tmp_path / "sessions" / name / "results" / "meta.json").read_text())
            assert meta["config"]["execution"]["where"] == cluster[0].scheduler_address


# Last: the killed worker's replacement would still be starting for a test after it.
def test_a_worker_killed_mid_run_loses_no_frame(cluster, detections_session, in_process_tracks, tmp_path):
    _, client = cluster
    killed: list[int] = []

    def kill_a_busy_worker(stage: str, done: int, total: int) -> None:
        if killed:
            return
        busy = [w for w, keys in client.processing().items() if keys]
        if busy:
            pid = client.run(os.getpid, workers=busy[:1])[busy[0]]
            os.kill(pid, signal.SIGKILL)
            killed.append(pid)

    tracks = _run_tracks(
        detections_session, tmp_path / "r", execution=_on(cluster, chunk_frames=3), progress=kill_a_busy_worker
    )
    assert killed, "no worker was busy to kill"
    _assert_same_tracks(tracks, in_process_tracks)


def test_the_app_starts_one_local_cluster_for_its_runs_and_stops_it(tmp_path):
    from app.jobs import ClusterSettings, JobRunner
    from app.workspace import Workspace

    (tmp_path / "sessions").mkdir()
    jobs = JobRunner(Workspace(tmp_path / "sessions"), runner="x:y", cluster=ClusterSettings(workers=1, chunk_frames=7))
    args = jobs._cluster_args()
    assert args[0] == "--scheduler" and args[2:] == ["--chunk-frames", "7"]
    assert jobs._cluster_args() == args  # the same cluster for the next run
    with distributed.Client(args[1], timeout=10) as client:
        assert len(client.nthreads()) == 1
    jobs.shutdown()
    with pytest.raises(SchedulerError), open_executor(ExecutorConfig(scheduler=args[1], connect_timeout_s=1.0)):
        pass  # gone with the app


def test_run_command_takes_the_cluster_options_and_refuses_bad_ones(capsys):
    from voxeltrack.cli import build_parser

    args = build_parser().parse_args(["run", "S", "--workers", "2", "--chunk-frames", "16"])
    assert (args.workers, args.scheduler, args.chunk_frames) == (2, None, 16)
    args = build_parser().parse_args(["run", "S", "--scheduler", "tcp://10.0.0.1:8786"])
    assert (args.workers, args.scheduler, args.chunk_frames) == (0, "tcp://10.0.0.1:8786", 64)
    for bad, said in (
        (["--chunk-frames", "0"], "--chunk-frames: must be at least 1"),
        (["--workers", "-1"], "--workers: must be at least 0"),
        (["--workers", "2", "--scheduler", "tcp://a:1"], "not allowed with argument --workers"),
    ):
        with pytest.raises(SystemExit):
            build_parser().parse_args(["run", "S", *bad])
        assert said in capsys.readouterr().err

import json
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from voxeltrack.camera import look_at
from voxeltrack.errors import VoxelTrackError
from voxeltrack.io import atomic
from voxeltrack.io.results import FrameRecord, ResultsWriter, RunMeta, open_results
from voxeltrack.poses import Poses3D
from voxeltrack.tracks import read_tracks
from voxeltrack.volume import Space

REPO = Path(__file__).resolve().parents[2]


def make_meta(num_views: int = 3, *, session: str = "demo") -> RunMeta:
    cams = tuple(
        look_at(
            f"cam{v}",
            np.array([4000 * np.cos(v), 4000 * np.sin(v), 2500.0]),
            np.array([0.0, 0.0, 1000.0]),
            focal=600.0,
            image_size=(640, 480),
        )
        for v in range(num_views)
    )
    space = Space.with_voxel_size([0, 0, 1000], [8000, 8000, 2000], 50.0)
    return RunMeta(session, cams, space, frame_rate=25.0, config={"tracker": {"gate_mm": 500.0}})


def make_record(frame: int, *, people: int = 3, voxels: int = 1000, views: int = 3, seed: int = 0) -> FrameRecord:
    rng = np.random.default_rng(seed + frame)
    joints = rng.normal(0, 500, (people, 15, 3)) + [0, 0, 1000]
    ids = np.arange(people) + 1
    ids[-1:] = -1  # the last pose belongs to no confirmed track
    boxes = rng.uniform(0, 400, (people, views, 4))
    boxes[0, 0] = np.nan  # person 0 not in view 0
    return FrameRecord(
        frame=frame,
        poses=Poses3D(joints=joints, scores=rng.uniform(0.3, 1, people)),
        track_ids=ids,
        root_peaks=rng.normal(0, 1000, (people + 2, 3)),
        root_scores=rng.uniform(0, 1, people + 2),
        voxel_index=rng.integers(0, [160, 160, 40], (voxels, 3)),
        voxel_value=rng.uniform(0.15, 1, voxels),
        voxel_joint=rng.integers(0, 15, voxels),
        occlusion_weights=rng.uniform(0, 1, (people, views)),
        occlusion_boxes=boxes,
        occlusion_depth=rng.uniform(1000, 6000, (people, views)),
        linking={"matches": [[0, 1], [1, 2]], "cost": np.float32(0.25), "new": np.array([3])},
    )


def write_run(out: Path, frames: range, *, seed: int = 0, session: str = "demo") -> None:
    with ResultsWriter(out, make_meta(session=session)) as w:
        for f in frames:
            w.write(make_record(f, seed=seed))
        w.finish()


def test_records_read_back_equal_within_stored_precision(tmp_path: Path):
    out = tmp_path / "results"
    write_run(out, range(4))
    with open_results(out) as r:
        assert r.num_frames == 4 and r.frame_numbers.tolist() == [0, 1, 2, 3]
        for f in (2, 0, 3):
            a, b = make_record(f), r.frame(f)
            assert b.frame == f
            np.testing.assert_allclose(b.poses.joints, a.poses.joints, rtol=1e-6, atol=1e-3)
            np.testing.assert_allclose(b.poses.scores, a.poses.scores, rtol=1e-6)
            assert np.array_equal(b.track_ids, a.track_ids)
            np.testing.assert_allclose(b.root_peaks, a.root_peaks, rtol=1e-6, atol=1e-3)
            assert np.array_equal(b.voxel_index, a.voxel_index) and b.voxel_index.dtype == np.int16
            assert np.array_equal(b.voxel_value, a.voxel_value) and b.voxel_value.dtype == np.float16
            assert np.array_equal(b.voxel_joint, a.voxel_joint) and b.voxel_joint.dtype == np.uint8
            np.testing.assert_allclose(b.occlusion_boxes, a.occlusion_boxes, rtol=1e-6, atol=1e-3)
            assert np.isnan(b.occlusion_boxes[0, 0]).all()
            np.testing.assert_allclose(b.occlusion_weights, a.occlusion_weights, rtol=1e-6)
            np.testing.assert_allclose(b.occlusion_depth, a.occlusion_depth, rtol=1e-6)
            assert b.linking == {"matches": [[0, 1], [1, 2]], "cost": 0.25, "new": [3]}


def test_meta_keeps_session_cameras_space_and_config(tmp_path: Path):
    out = tmp_path / "results"
    write_run(out, range(1))
    meta, want = open_results(out).meta, make_meta()
    assert meta.session == "demo" and meta.frame_rate == 25.0 and meta.config == {"tracker": {"gate_mm": 500.0}}
    assert meta.camera_names == ("cam0", "cam1", "cam2")
    for a, b in zip(meta.cameras, want.cameras, strict=True):
        assert np.array_equal(a.K, b.K) and np.array_equal(a.R, b.R) and np.array_equal(a.t, b.t)
        assert a.image_size == b.image_size
    assert meta.space.shape == want.space.shape and np.array_equal(meta.space.center, want.space.center)
    assert np.array_equal(meta.space.R_world_space, want.space.R_world_space)


def test_run_writes_tracks_json_of_the_tracked_poses_for_every_frame(tmp_path: Path):
    out = tmp_path / "results"
    with ResultsWriter(out, make_meta()) as w:
        for f in range(3):
            w.write(make_record(f))
        w.write(FrameRecord(3, Poses3D.empty(), track_ids=np.zeros(0)))  # nobody in frame 3
        w.finish()
    tracks = read_tracks(out / "tracks.json")
    assert tracks.frame_numbers.tolist() == [0, 1, 2, 3]
    assert [ft.ids.tolist() for ft in tracks] == [[1, 2], [1, 2], [1, 2], []]  # id -1 is left out
    np.testing.assert_allclose(tracks.frame(1).joints, make_record(1).poses.joints[:2], atol=0.005)
    assert open_results(out).tracks() == tracks


def test_a_frame_with_50k_voxels_10_people_5_views_costs_under_half_a_megabyte(tmp_path: Path):
    meta = make_meta(num_views=5)
    with ResultsWriter(tmp_path / "results", meta) as w:
        w.write(make_record(0, people=10, voxels=50_000, views=5))
        w.finish()
    size = (tmp_path / "results" / "frames.bin").stat().st_size
    assert size < 500_000


def test_a_run_killed_midway_leaves_the_previous_results_intact(tmp_path: Path):
    out = tmp_path / "results"
    write_run(out, range(3), seed=1, session="first")
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    script = textwrap.dedent(
        f"""
        import sys, time
        sys.path.insert(0, {str(REPO / "tests" / "io")!r})
        from test_results import make_meta, make_record
        from voxeltrack.io.results import ResultsWriter
        w = ResultsWriter({str(out)!r}, make_meta(session="second"))
        for f in range(10_000):
            w.write(make_record(f, seed=2))
            if f == 5:
                print("half way", flush=True)
            time.sleep(0.001)
        """
    )
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, cwd=REPO)
    assert proc.stdout is not None
    assert proc.stdout.readline() == b"half way\n"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert open_results(out).meta.session == "first"
    stale = [p for p in tmp_path.iterdir() if p.name.startswith(".results.tmp-")]
    assert len(stale) == 1  # the dead run's folder, never published
    write_run(out, range(2), session="third")  # the next run removes it and replaces the results
    assert [p.name for p in tmp_path.iterdir()] == ["results"]
    assert open_results(out).meta.session == "third" and open_results(out).num_frames == 2


def test_leaving_the_writer_without_finish_discards_the_run(tmp_path: Path):
    out = tmp_path / "results"
    write_run(out, range(2), session="old")
    with pytest.raises(RuntimeError, match="boom"), ResultsWriter(out, make_meta(session="new")) as w:
        w.write(make_record(0))
        raise RuntimeError("boom")
    assert open_results(out).meta.session == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["results"]


def test_writer_refuses_to_replace_a_folder_that_holds_other_files(tmp_path: Path):
    session = tmp_path / "session"
    session.mkdir()
    (session / "calibration.json").write_text("{}")
    with pytest.raises(VoxelTrackError, match="calibration.json"):
        ResultsWriter(session, make_meta())
    assert (session / "calibration.json").exists()


def test_writer_refuses_records_that_do_not_fit_the_run(tmp_path: Path):
    with ResultsWriter(tmp_path / "results", make_meta(num_views=3)) as w:
        with pytest.raises(ValueError, match="4 views"):
            w.write(make_record(0, views=4))
        w.write(make_record(0))
        with pytest.raises(ValueError, match="written already"):
            w.write(make_record(0))
        bad = FrameRecord(
            1,
            Poses3D.empty(),
            np.zeros(0),
            np.zeros((0, 3)),
            np.zeros(0),
            np.array([[0, 0, 500]]),
            np.ones(1),
            np.ones(1),
        )
        with pytest.raises(ValueError, match="outside the space"):
            w.write(bad)


def test_reader_reports_missing_and_damaged_results(tmp_path: Path):
    with pytest.raises(VoxelTrackError, match="no results here"):
        open_results(tmp_path / "nothing")
    out = tmp_path / "results"
    write_run(out, range(2))
    with pytest.raises(KeyError):
        open_results(out).frame(7)
    meta = json.loads((out / "meta.json").read_text())
    (out / "meta.json").write_text(json.dumps({**meta, "format": "other/1"}))
    with pytest.raises(VoxelTrackError, match="meta.json"):
        open_results(out)


def test_reader_finds_results_parked_by_an_interrupted_swap(tmp_path: Path):
    out = tmp_path / "results"
    write_run(out, range(2))
    os.rename(out, atomic.previous_name(out))  # as if killed between the two renames of replace_dir
    assert open_results(out).num_frames == 2

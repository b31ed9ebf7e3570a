"""Short gaps in a track filled (gaps.py): the straight line between the frames either side, in tracks.json only."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from voxeltrack.camera import project_views
from voxeltrack.demo import write_synthetic_session
from voxeltrack.gaps import GapConfig, fill_gaps
from voxeltrack.io.results import open_results
from voxeltrack.io.session import load_session
from voxeltrack.pipeline import run_session
from voxeltrack.tracks import FrameTracks, Tracks, read_tracks


def _walk(frames: int, missing: dict[int, range]) -> Tracks:
    """Tracks 1 and 2 walking 40 mm a frame along x, 1 m apart; track ``k`` absent in frames ``missing[k]``."""
    out = []
    for t in range(frames):
        ids = [k for k in (1, 2) if t not in missing.get(k, range(0))]
        joints = [np.full((15, 3), [40.0 * t, 1000.0 * k, 900.0]) + np.arange(15)[:, None] for k in ids]
        scores = [0.9 if t % 2 else 0.7 for _ in ids]
        out.append(FrameTracks(t, np.array(ids), np.array(scores), np.array(joints).reshape(-1, 15, 3)))
    return Tracks(tuple(out))


def test_a_gap_of_a_few_frames_takes_the_straight_line_and_the_lower_score():
    tracks = _walk(12, {1: range(3, 6), 2: range(7, 8)})
    filled = fill_gaps(tracks, 25.0)
    for t in range(12):
        ft = filled.frame(t)
        assert sorted(ft.ids.tolist()) == [1, 2], t
        for k in (1, 2):
            row = ft.index_of(k)
            np.testing.assert_allclose(
                ft.joints[row], np.full((15, 3), [40.0 * t, 1000.0 * k, 900.0]) + np.arange(15)[:, None]
            )
    assert filled.frame(4).scores[filled.frame(4).index_of(1)] == 0.7  # frames 2 and 6 scored 0.7 and 0.7
    assert filled.frame(7).scores[filled.frame(7).index_of(2)] == 0.7  # frames 6 (0.7) and 8 (0.9)
    assert filled.frame(2) == tracks.frame(2)  # frames without a gap are left as they were


def test_a_gap_longer_than_a_fifth_of_a_second_a_tracks_ends_and_a_slow_rate_are_left():
    tracks = _walk(14, {1: range(2, 8)})  # six frames at 25 fps: 0.24 s
    assert fill_gaps(tracks, 25.0) == tracks
    ends = _walk(8, {1: range(0, 2), 2: range(6, 8)})  # before a track's first frame and after its last
    assert fill_gaps(ends, 25.0) == ends
    two = _walk(8, {1: range(3, 5)})
    assert fill_gaps(two, 7.5) == two  # 0.2 s at 7.5 fps is one frame
    assert len(fill_gaps(_walk(8, {1: range(3, 4)}), 7.5).frame(3)) == 2
    assert fill_gaps(two, 25.0, GapConfig(max_gap_s=0.0)) == two
    with pytest.raises(ValueError, match="max_gap_s"):
        GapConfig(max_gap_s=-1.0)


def test_a_run_fills_a_person_missing_from_every_view_in_tracks_json_and_not_in_its_store(tmp_path: Path):
    folder = write_synthetic_session(tmp_path / "demo", num_frames=10, num_people=2, seed=3)
    session = load_session(folder)
    truth = read_tracks(folder / "ground_truth.json")
    gone = range(4, 6)
    # Person 0's detections taken out of every view in frames 4 and 5: the 3D stage cannot find them there.
    for camera in session.cameras:
        path = folder / "detections" / f"{camera.name}.json"
        doc = json.loads(path.read_text())
        for frame in doc["frames"]:
            if frame["frame"] not in gone or not frame["people"]:
                continue
            pixels = project_views([camera], truth.frame(frame["frame"]).joints[0])[0][0]  # (J, 2)
            seen = [np.asarray(p["keypoints"], float) for p in frame["people"]]
            off = [np.nanmean(np.where(k[:, 2:] > 0, np.abs(k[:, :2] - pixels), np.nan)) for k in seen]
            del frame["people"][int(np.nanargmin(off))]
        path.write_text(json.dumps(doc))
    out = run_session(load_session(folder), tmp_path / "results")
    tracks = read_tracks(out / "tracks.json")
    with open_results(out) as store:
        stored = [len(store.frame(t).poses.joints) for t in range(10)]
        assert store.meta.config["gaps"] == {"max_gap_s": 0.2}
    assert stored[3] == 2 and stored[4] == stored[5] == 1 and stored[6] == 2, stored
    for t in gone:
        ft = tracks.frame(t)
        assert len(ft) == 2
        error = np.linalg.norm(ft.joints - truth.frame(t).joints[0][None], axis=-1).mean(axis=1).min()
        assert error < 60.0, (t, error)  # the filled pose is where person 0 walked
    assert len({int(i) for ft in tracks for i in ft.ids}) == 2  # under the ids it had either side

import json
from pathlib import Path

import numpy as np
import pytest

from voxeltrack import skeleton
from voxeltrack.errors import VoxelTrackError
from voxeltrack.io.export import (
    _R_osim_world,
    read_csv,
    read_easymocap,
    read_tracks,
    read_trc,
    read_trc_folder,
    up_axis,
    write_csv,
    write_easymocap,
    write_tracks,
    write_trc,
)
from voxeltrack.tracks import FrameTracks, Tracks


def make_tracks(joint_names: tuple[str, ...] = skeleton.JOINTS) -> Tracks:
    """Frames 0-5; id 4 in every frame but 2, id 7 in frames 1-3 (so its TRC has no gap), frame 5 empty."""
    rng = np.random.default_rng(3)
    frames = []
    for f in range(6):
        ids = [] if f == 5 else ([4] if f != 2 else []) + ([7] if 1 <= f <= 3 else [])
        joints = rng.normal(0, 400, (len(ids), len(joint_names), 3)) + [500, -300, 900]
        frames.append(FrameTracks(f, np.array(ids), rng.uniform(0.4, 1, len(ids)), joints))
    return Tracks(tuple(frames), joint_names)


def assert_same_people(a: Tracks, b: Tracks, *, atol: float) -> None:
    assert a.frame_numbers.tolist() == b.frame_numbers.tolist()
    for fa, fb in zip(a, b, strict=True):
        assert fa.ids.tolist() == fb.ids.tolist()
        np.testing.assert_allclose(fb.joints, fa.joints, atol=atol)


def test_tracks_json_export_round_trip(tmp_path: Path):
    tracks = make_tracks()
    write_tracks(tmp_path / "tracks.json", tracks)
    assert_same_people(tracks, read_tracks(tmp_path / "tracks.json"), atol=0.005)


def test_csv_round_trip_within_rounding(tmp_path: Path):
    tracks = make_tracks()
    write_csv(tmp_path / "tracks.csv", tracks)
    back = read_csv(tmp_path / "tracks.csv").with_frames(tracks.frame_numbers)
    assert_same_people(tracks, back, atol=0.005 + 1e-9)
    assert back.joint_names == skeleton.JOINTS


def test_csv_has_the_documented_header_and_one_row_per_joint(tmp_path: Path):
    write_csv(tmp_path / "tracks.csv", make_tracks())
    lines = (tmp_path / "tracks.csv").read_text().splitlines()
    assert lines[0] == "frame,id,joint,x,y,z"
    people = sum(len(ft) for ft in make_tracks())
    assert len(lines) == 1 + 15 * people
    frame, pid, joint = lines[1].split(",")[:3]
    assert (frame, pid, joint) == ("0", "4", "neck")


def test_csv_reader_rejects_a_person_with_missing_joints(tmp_path: Path):
    write_csv(tmp_path / "tracks.csv", make_tracks())
    lines = (tmp_path / "tracks.csv").read_text().splitlines()
    (tmp_path / "cut.csv").write_text("\n".join(lines[:-1]) + "\n")
    with pytest.raises(VoxelTrackError, match=r"cut.csv: id 4 in frame 4 lacks joint\(s\) r_ankle"):
        read_csv(tmp_path / "cut.csv")


def test_trc_round_trip_one_file_per_track(tmp_path: Path):
    tracks = make_tracks()
    paths = write_trc(tmp_path / "trc", tracks, frame_rate=30.0, stem="demo")
    assert [p.name for p in paths] == ["demo_P4.trc", "demo_P7.trc"]
    back = read_trc_folder(tmp_path / "trc").with_frames(tracks.frame_numbers)
    assert_same_people(tracks, back, atol=0.0005 + 1e-9)  # 1 um in metres


def test_trc_header_follows_the_opensim_layout(tmp_path: Path):
    path = write_trc(tmp_path / "trc", make_tracks(), frame_rate=25.0)[1]  # id 7: frames 1-3
    lines = path.read_text().split("\n")
    assert lines[0] == "PathFileType\t4\t(X/Y/Z)\ttracks_P7.trc"
    assert lines[1].split("\t") == [
        "DataRate", "CameraRate", "NumFrames", "NumMarkers", "Units", "OrigDataRate", "OrigDataStartFrame",
        "OrigNumFrames",
    ]  # fmt: skip
    assert lines[2].split("\t") == ["25", "25", "3", "15", "m", "25", "2", "3"]
    markers = [m for m in lines[3].split("\t")[2:] if m]
    assert markers[:4] == ["Neck", "Nose", "CHip", "LShoulder"] and len(markers) == 15
    assert lines[4].split("\t")[:5] == ["", "", "X1", "Y1", "Z1"]
    first = lines[5].split("\t")
    assert first[:2] == ["2", "0.040000"] and len(first) == 2 + 45  # frame 1 -> Frame# 2, t = 1/25 s


def test_trc_is_y_up_in_metres_and_leaves_gaps_empty(tmp_path: Path):
    tracks = make_tracks()
    path = write_trc(tmp_path / "trc", tracks, frame_rate=30.0)[0]  # id 4: frames 0-4, absent in frame 2
    rows = [line.split("\t") for line in path.read_text().splitlines()[5:]]
    assert [r[0] for r in rows] == ["1", "2", "3", "4", "5"]
    assert rows[2][2:] == [""] * 45  # frame 2: no data
    x, y, z = tracks.frame(0).joints[0, 0]  # neck of id 4 in frame 0, world z up, mm
    assert [float(v) for v in rows[0][2:5]] == pytest.approx([y / 1000, z / 1000, x / 1000], abs=1e-6)


@pytest.mark.parametrize("up", ["+x", "-x", "+y", "-y", "+z", "-z"])
def test_osim_rotation_is_proper_and_puts_the_world_up_axis_on_y(up):
    R = _R_osim_world(up)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    world_up = np.zeros(3)
    world_up["xyz".index(up[1])] = 1.0 if up[0] == "+" else -1.0
    np.testing.assert_allclose(R @ world_up, [0, 1, 0], atol=1e-12)


def test_trc_round_trip_in_a_y_down_world(tmp_path: Path):
    tracks = make_tracks()
    write_trc(tmp_path / "trc", tracks, frame_rate=30.0, up="-y", units="mm", marker_names="joints")
    back = read_trc_folder(tmp_path / "trc", up="-y").with_frames(tracks.frame_numbers)
    assert_same_people(tracks, back, atol=0.0005 + 1e-9)
    trc = read_trc(tmp_path / "trc" / "tracks_P4.trc", up="-y")
    assert trc.units == "mm" and trc.markers == skeleton.JOINTS and trc.frame_rate == 30.0


def test_up_axis_reads_the_space_rotation():
    assert up_axis(np.eye(3)) == "+z"
    R_panoptic = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])  # space z (up) = world -y
    assert up_axis(R_panoptic) == "-y"


def test_easymocap_round_trip_in_body25(tmp_path: Path):
    tracks = make_tracks()
    write_easymocap(tmp_path / "keypoints3d", tracks)
    files = sorted(p.name for p in (tmp_path / "keypoints3d").iterdir())
    assert files == [f"{f:06d}.json" for f in range(6)]  # empty frames too
    doc = json.loads((tmp_path / "keypoints3d" / "000001.json").read_text())
    assert [p["id"] for p in doc] == [4, 7] and len(doc[0]["keypoints3d"]) == 25
    body25 = skeleton.LAYOUT_JOINTS["body25"]
    neck = doc[0]["keypoints3d"][body25.index("neck")]
    np.testing.assert_allclose(neck[:3], tracks.frame(1).joints[0, 0] / 1000, atol=1e-6)  # metres
    assert neck[3] == pytest.approx(tracks.frame(1).scores[0], abs=1e-6)
    assert doc[0]["keypoints3d"][body25.index("l_eye")] == [0, 0, 0, 0]  # not tracked: conf 0
    back = read_easymocap(tmp_path / "keypoints3d")
    assert_same_people(tracks, back, atol=0.0005 + 1e-9)
    for fa, fb in zip(tracks, back, strict=True):
        np.testing.assert_allclose(fb.scores, fa.scores, atol=1e-6)


def test_easymocap_round_trip_in_the_tracks_own_order(tmp_path: Path):
    tracks = make_tracks()
    write_easymocap(tmp_path / "k3d", tracks, layout="panoptic15")
    assert len(json.loads((tmp_path / "k3d" / "000000.json").read_text())[0]["keypoints3d"]) == 15
    assert_same_people(tracks, read_easymocap(tmp_path / "k3d"), atol=0.0005 + 1e-9)


def test_a_new_export_replaces_the_old_one_whole(tmp_path: Path):
    tracks = make_tracks()
    write_trc(tmp_path / "trc", tracks, frame_rate=30.0)
    merged = tracks.replace_frames({i: ft.with_ids(np.where(ft.ids == 7, 9, ft.ids)) for i, ft in enumerate(tracks)})
    write_trc(tmp_path / "trc", merged, frame_rate=30.0)
    assert sorted(p.name for p in (tmp_path / "trc").iterdir()) == ["tracks_P4.trc", "tracks_P9.trc"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["trc"]  # no temporary folders left


def test_folder_exports_refuse_to_replace_a_folder_of_other_files(tmp_path: Path):
    (tmp_path / "session").mkdir()
    (tmp_path / "session" / "calibration.json").write_text("{}")
    with pytest.raises(VoxelTrackError, match="calibration.json"):
        write_trc(tmp_path / "session", make_tracks(), frame_rate=30.0)
    with pytest.raises(VoxelTrackError, match="calibration.json"):
        write_easymocap(tmp_path / "session", make_tracks())
    assert [p.name for p in (tmp_path / "session").iterdir()] == ["calibration.json"]


def test_read_trc_takes_a_file_as_other_tools_write_it(tmp_path: Path):
    # OpenSim's own writer puts a blank line after the axis labels; Pose2Sim ends header lines with tabs.
    text = (
        "PathFileType\t4\t(X/Y/Z)\tother.trc\n"
        "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames\n"
        "60.0\t60.0\t2\t2\tm\t60.0\t1\t2\n"
        "Frame#\tTime\tNeck\t\t\tCHip\t\t\t\n"
        "\t\tX1\tY1\tZ1\tX2\tY2\tZ2\n"
        "\n"
        "1\t0.0\t0.1\t1.5\t0.2\t0.1\t1.0\t0.2\n"
        "2\t0.016667\t0.1\t1.5\t0.3\t\t\t\n"
    )
    (tmp_path / "other.trc").write_text(text)
    trc = read_trc(tmp_path / "other.trc")
    assert trc.markers == ("Neck", "CHip") and trc.frames.tolist() == [0, 1] and trc.frame_rate == 60.0
    np.testing.assert_allclose(trc.points[0, 0], [200.0, 100.0, 1500.0])  # Y-up metres -> world z-up mm
    assert np.isnan(trc.points[1, 1]).all()

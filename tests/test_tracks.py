import json
from pathlib import Path

import numpy as np
import pytest

from voxeltrack import skeleton
from voxeltrack.errors import VoxelTrackError
from voxeltrack.tracks import FORMAT, FrameTracks, Tracks, read_tracks, tracks_from_json, write_tracks


def make_tracks(
    num_frames: int = 6, *, seed: int = 0, joint_names: tuple[str, ...] = skeleton.JOINTS, empty: tuple = (2,)
) -> Tracks:
    """Three people (ids 1, 2, 5); person 5 only from frame 3 on; frames in ``empty`` have nobody."""
    rng = np.random.default_rng(seed)
    J = len(joint_names)
    frames = []
    for f in range(num_frames):
        ids = [] if f in empty else [1, 2] + ([5] if f >= 3 else [])
        joints = rng.normal(0, 300, (len(ids), J, 3)) + np.array([0, 0, 1000])
        frames.append(FrameTracks(f, np.array(ids), rng.uniform(0.5, 1, len(ids)), joints))
    return Tracks(tuple(frames), joint_names)


def test_tracks_json_round_trip_within_rounding(tmp_path: Path):
    tracks = make_tracks()
    write_tracks(tmp_path / "tracks.json", tracks)
    back = read_tracks(tmp_path / "tracks.json")
    assert back.joint_names == tracks.joint_names
    assert np.array_equal(back.frame_numbers, tracks.frame_numbers)
    for a, b in zip(tracks.frames, back.frames, strict=True):
        assert np.array_equal(a.ids, b.ids)
        np.testing.assert_allclose(b.joints, a.joints, atol=0.005 + 1e-9)
        np.testing.assert_allclose(b.scores, a.scores, atol=5e-5 + 1e-12)


def test_tracks_json_rewrite_is_byte_identical(tmp_path: Path):
    write_tracks(tmp_path / "a.json", make_tracks())
    write_tracks(tmp_path / "b.json", read_tracks(tmp_path / "a.json"))
    assert (tmp_path / "a.json").read_bytes() == (tmp_path / "b.json").read_bytes()


def test_tracks_json_follows_the_contract_layout(tmp_path: Path):
    write_tracks(tmp_path / "tracks.json", make_tracks(num_frames=4, empty=(0, 2)))
    doc = json.loads((tmp_path / "tracks.json").read_text())
    assert doc["format"] == "voxeltrack.tracks/1" and doc["units"] == "mm"
    assert doc["joints"] == list(skeleton.JOINTS)
    assert [f["frame"] for f in doc["frames"]] == [0, 1, 2, 3]  # empty frames are listed too
    assert doc["frames"][0] == {"frame": 0, "people": []}
    person = doc["frames"][1]["people"][0]
    assert set(person) == {"id", "score", "joints"}
    assert isinstance(person["id"], int) and len(person["joints"]) == 15
    assert all(len(xyz) == 3 for xyz in person["joints"])


def test_extra_joints_after_the_fifteen_survive_a_round_trip(tmp_path: Path):
    names = (*skeleton.JOINTS, "l_big_toe", "r_big_toe")
    tracks = make_tracks(joint_names=names)
    write_tracks(tmp_path / "tracks.json", tracks)
    back = read_tracks(tmp_path / "tracks.json")
    assert back.joint_names == names and back.frames[1].joints.shape == (2, 17, 3)


def _doc(**changes):
    doc = {
        "format": FORMAT,
        "units": "mm",
        "joints": list(skeleton.JOINTS),
        "frames": [{"frame": 0, "people": [{"id": 1, "score": 0.9, "joints": [[0, 0, 0]] * 15}]}],
    }
    doc.update(changes)
    return doc


def _person(**changes):
    person = {"id": 1, "score": 0.9, "joints": [[0, 0, 0]] * 15}
    person.update(changes)
    return person


@pytest.mark.parametrize(
    ("doc", "words"),
    [
        (_doc(format="voxeltrack.tracks/9"), "format"),
        (_doc(units="m"), "units"),
        (_doc(joints=list(skeleton.JOINTS[::-1])), "start with the 15 joints"),
        (_doc(frames=[{"frame": 0, "people": [_person(joints=[[0, 0, 0]] * 14)]}]), "15 [x, y, z]"),
        (_doc(frames=[{"frame": 0, "people": [_person(), _person()]}]), "id 1 is given to two people"),
        (_doc(frames=[{"frame": 1, "people": []}, {"frame": 0, "people": []}]), "frame 0 follows frame 1"),
        (_doc(frames=[{"frame": 0, "people": [_person(score="high")]}]), "'score' must be a number"),
        (_doc(frames=[{"frame": 0, "people": [_person(id=True)]}]), "'id' must be a non-negative integer"),
        (_doc(frames=[{"frame": 0, "people": [_person(id=-1)]}]), "'id' must be a non-negative integer, got -1"),
        (_doc(frames=[{"frame": "0", "people": []}]), "integer 'frame'"),
        ([], "top level"),
    ],
)
def test_read_rejects_bad_input_with_a_one_line_error_naming_the_file(tmp_path: Path, doc, words):
    path = tmp_path / "bad_tracks.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(VoxelTrackError) as info:
        read_tracks(path)
    message = str(info.value)
    assert "bad_tracks.json" in message and words in message and "\n" not in message


def test_read_rejects_a_truncated_file(tmp_path: Path):
    path = tmp_path / "tracks.json"
    write_tracks(path, make_tracks())
    path.write_bytes(path.read_bytes()[:-40])
    with pytest.raises(VoxelTrackError, match="not valid JSON"):
        read_tracks(path)


def test_failed_write_keeps_the_old_file_and_leaves_no_temp_file(tmp_path: Path):
    path = tmp_path / "tracks.json"
    write_tracks(path, make_tracks())
    before = path.read_bytes()
    bad = make_tracks()
    bad = bad.replace_frames({1: FrameTracks(1, np.array([1]), np.array([0.9]), np.full((1, 15, 3), np.nan))})
    with pytest.raises(ValueError, match="finite"):
        write_tracks(path, bad)
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["tracks.json"]


def test_frame_tracks_refuses_two_people_with_one_id():
    with pytest.raises(ValueError, match="id 3 is given to two people"):
        FrameTracks(7, np.array([3, 3]), np.ones(2), np.zeros((2, 15, 3)))


def test_frame_arrays_are_read_only_copies():
    joints = np.zeros((1, 15, 3))
    ft = FrameTracks(0, np.array([1]), np.array([0.5]), joints)
    joints[0, 0, 0] = 99.0  # the caller's array stays theirs
    assert ft.joints[0, 0, 0] == 0.0
    with pytest.raises(ValueError):
        ft.joints[0, 0, 0] = 1.0


def test_track_queries_give_frames_trajectory_and_next_id():
    tracks = make_tracks()
    assert tracks.ids.tolist() == [1, 2, 5]
    assert tracks.next_id() == 6
    assert tracks.frames_of(5).tolist() == [3, 4, 5]
    assert tracks.frames_of(1).tolist() == [0, 1, 3, 4, 5]
    frames, joints, scores = tracks.trajectory(5)
    assert frames.tolist() == [3, 4, 5] and joints.shape == (3, 15, 3) and scores.shape == (3,)
    assert np.array_equal(joints[0], tracks.frame(3).joints[2])
    assert list(tracks.span(1, 3)) == [1, 2, 3]  # inclusive at both ends
    assert list(tracks.span(None, 0)) == [0] and list(tracks.span(4, None)) == [4, 5]


def test_with_frames_fills_missing_frames_empty():
    tracks = Tracks((FrameTracks(2, np.array([1]), np.ones(1), np.ones((1, 15, 3))),))
    full = tracks.with_frames(range(5))
    assert full.frame_numbers.tolist() == [0, 1, 2, 3, 4]
    assert [len(ft) for ft in full] == [0, 0, 1, 0, 0]
    assert full.frame(2) is tracks.frame(2)


def test_tracks_from_json_accepts_what_tracks_to_json_gives():
    from voxeltrack.tracks import tracks_to_json

    tracks = make_tracks()
    back = tracks_from_json(json.loads(json.dumps(tracks_to_json(tracks))))
    assert [ft.ids.tolist() for ft in back] == [ft.ids.tolist() for ft in tracks]


def test_replace_frames_refuses_a_frame_of_another_number_and_keeps_queries_right():
    tracks = make_tracks()
    with pytest.raises(ValueError, match="frame 1 cannot be replaced by frame 4"):
        tracks.replace_frames({1: tracks.frames[4]})
    moved = tracks.replace_frames({4: tracks.frames[4].with_ids(np.array([1, 2, 9]))})
    assert moved.frames_of(9).tolist() == [4] and moved.frames_of(5).tolist() == [3, 5]
    assert moved.ids.tolist() == [1, 2, 5, 9] and moved.next_id() == 10
    assert moved.frame_numbers.tolist() == tracks.frame_numbers.tolist()

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from tests.io.rig_fixtures import SHARED, ring_rig, write_detections
from voxeltrack.errors import VoxelTrackError
from voxeltrack.io.calibration import save_calibration
from voxeltrack.io.session import load_session, write_session_json


def _session(root: Path, cameras=("0", "1", "2", "3")) -> Path:
    save_calibration(root / "calibration.json", ring_rig())
    for name in cameras:
        write_detections(root / "detections" / f"{name}.json")
    return root


def _write_video(path: Path, frames: int, size=(640, 480)) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, size)
    for i in range(frames):
        writer.write(np.full((size[1], size[0], 3), 10 * i, dtype=np.uint8))
    writer.release()


def _error(root: Path) -> str:
    with pytest.raises(VoxelTrackError) as info:
        load_session(root)
    message = str(info.value)
    assert "\n" not in message
    return message


def test_detections_only_session_loads_with_a_fitted_space(tmp_path):
    session = load_session(_session(tmp_path))
    assert session.camera_names == ("0", "1", "2", "3")
    assert session.num_frames == 3 and session.first_frame == 0 and session.frame_rate == 25.0
    assert session.space_source == "fitted" and "capture space fitted" in session.space_report
    assert session.space.contains(np.array([0.0, 0.0, 1000.0]))
    assert session.detections is not None and session.detections["2"].frames[0].people.shape == (1, 15, 3)
    assert session.name == tmp_path.name and session.videos == {} and session.images == {}


def test_session_json_sets_name_rate_and_space(tmp_path):
    root = _session(tmp_path)
    meta = {
        "name": "demo",
        "frame_rate": 50,
        "first_frame": 7,
        "space": {"center": [0, 0, 1000], "size": [4000, 5000, 2000]},
    }
    (root / "session.json").write_text(json.dumps(meta))
    session = load_session(root)
    assert (session.name, session.frame_rate, session.first_frame) == ("demo", 50.0, 7)
    assert session.space_source == "session.json"
    np.testing.assert_allclose(session.space.size, [4000, 5000, 2000])
    assert session.space.shape == (64, 80, 32)  # 62.5 mm voxels


def test_the_session_json_writer_writes_what_the_reader_reads(tmp_path):
    root = _session(tmp_path)
    write_session_json(root, name="demo", frame_rate=50, first_frame=7, space=([0, 0, 1000], [4000, 5000, 2000]))
    session = load_session(root)
    assert (session.name, session.frame_rate, session.first_frame) == ("demo", 50.0, 7)
    assert session.space_source == "session.json" and session.space.shape == (64, 80, 32)
    write_session_json(root, frame_rate=30)  # only what is given: the space is fitted again
    session = load_session(root)
    assert session.frame_rate == 30.0 and session.space_source == "fitted" and session.name == root.name
    assert sorted(p.name for p in root.iterdir()) == ["calibration.json", "detections", "session.json"]


def test_only_cameras_with_a_source_are_kept_in_calibration_order(tmp_path):
    session = load_session(_session(tmp_path, cameras=("3", "1")))
    assert session.camera_names == ("1", "3")
    assert len(session.calibration.cameras) == 4


def test_videos_give_frame_count_rate_and_image_size(tmp_path):
    save_calibration(tmp_path / "calibration.json", ring_rig())
    _write_video(tmp_path / "videos" / "0.avi", 5, size=(320, 240))
    _write_video(tmp_path / "videos" / "1.avi", 4, size=(320, 240))
    session = load_session(tmp_path)
    assert session.num_frames == 4 and session.frame_rate == pytest.approx(30.0)
    assert any("unequal lengths" in w for w in session.warnings)
    cam = session.cameras[0]
    assert cam.image_size == (320, 240)  # the calibration's 640x480 intrinsics, rescaled
    assert cam.K[0, 0] == pytest.approx(250.0)


def test_image_folders_are_sorted_by_frame_number(tmp_path):
    save_calibration(tmp_path / "calibration.json", ring_rig())
    for cam in ("0", "1"):
        for i in (10, 9, 100):
            (tmp_path / "images" / cam).mkdir(parents=True, exist_ok=True)
            cv2.imwrite(str(tmp_path / "images" / cam / f"img_{i}.png"), np.zeros((480, 640), np.uint8))
    session = load_session(tmp_path)
    assert [p.name for p in session.images["0"]] == ["img_9.png", "img_10.png", "img_100.png"]
    assert session.num_frames == 3


def test_a_source_for_an_unknown_camera_names_the_file_and_the_cameras(tmp_path):
    root = _session(tmp_path)
    write_detections(root / "detections" / "cam9.json")
    message = _error(root)
    assert "cam9.json" in message and "'cam9' is not in the calibration" in message and "0, 1, 2, 3" in message


def test_empty_or_one_camera_sessions_are_refused(tmp_path):
    assert "no calibration" in _error(tmp_path)
    save_calibration(tmp_path / "calibration.json", ring_rig())
    assert "no videos/, images/ or detections/" in _error(tmp_path)
    write_detections(tmp_path / "detections" / "0.json")
    assert "need at least 2 cameras" in _error(tmp_path)


def test_a_session_one_folder_down_is_pointed_at(tmp_path):
    _session(tmp_path / "upload" / "my_session")
    message = _error(tmp_path / "upload")
    assert "no calibration (but my_session/ has one: is that the session folder?)" in message


def test_bad_session_json_and_detections_are_named(tmp_path):
    root = _session(tmp_path)
    (root / "session.json").write_text('{"frame_rate": -1}')
    assert "session.json: 'frame_rate' must be a positive number" in _error(root)
    (root / "session.json").unlink()
    write_detections(root / "detections" / "2.json", layout="coco19")
    message = _error(root)
    assert "2.json: unknown layout 'coco19'" in message and "body25" in message


def test_detections_and_video_of_different_sizes_are_refused(tmp_path):
    root = _session(tmp_path)
    _write_video(root / "videos" / "0.avi", 3, size=(320, 240))
    assert "is 640x480 but 0.avi of camera '0' is 320x240" in _error(root)


def test_intrinsics_that_do_not_fit_the_images_are_refused(tmp_path):
    save_calibration(tmp_path / "calibration.json", ring_rig())
    _write_video(tmp_path / "videos" / "0.avi", 2, size=(320, 320))
    _write_video(tmp_path / "videos" / "1.avi", 2, size=(640, 480))
    assert "not a plain rescale" in _error(tmp_path)


def test_opencv_calibration_is_found_without_calibration_json(tmp_path):
    root = _session(tmp_path)
    (root / "calibration.json").rename(root / "rig.toml")
    save_calibration(root / "rig.toml", ring_rig(), format="toml")
    assert load_session(root).calibration.format == "toml"


@pytest.mark.skipif(not (SHARED / "panoptic_demo").exists(), reason="shared data not present")
def test_real_panoptic_image_session_keeps_the_five_views(tmp_path):
    shutil.copy(SHARED / "panoptic_demo" / "camera_parameters.json", tmp_path / "calibration.json")
    (tmp_path / "images").mkdir()
    for cam in ("00_03", "00_06", "00_12", "00_13", "00_23"):
        os.symlink((SHARED / "panoptic_demo" / cam).resolve(), tmp_path / "images" / cam)
    session = load_session(tmp_path)
    assert session.camera_names == ("00_03", "00_06", "00_12", "00_13", "00_23")
    assert session.num_frames == 4 and session.cameras[0].image_size == (1920, 1080)
    assert session.space.R_world_space[:, 2] @ np.array([0.0, -1.0, 0.0]) == pytest.approx(1.0)  # y down
    assert session.space.contains(np.array([0.0, -1000.0, 0.0]))  # the dome's centre, 1 m up


@pytest.mark.skipif(not (SHARED / "pizza_demo").exists(), reason="shared data not present")
def test_real_pizza_images_do_not_fit_their_1080p_intrinsics(tmp_path):
    shutil.copy(SHARED / "pizza_demo" / "calibration.json", tmp_path / "calibration.json")
    for i in range(5):
        (tmp_path / "images" / str(i)).mkdir(parents=True)
        os.symlink(
            (SHARED / "pizza_demo" / "images" / f"view_{i}.jpg").resolve(),
            tmp_path / "images" / str(i) / "0.jpg",
        )
    message = _error(tmp_path)
    assert "is 960x512" in message and "1920x1080" in message

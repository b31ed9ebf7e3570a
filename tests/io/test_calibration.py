from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from tests.io.rig_fixtures import SHARED, ring_rig
from voxeltrack.camera import Camera, project
from voxeltrack.errors import VoxelTrackError
from voxeltrack.io.calibration import load_calibration, save_calibration

FIXTURES = Path(__file__).resolve().parents[1] / "fixtures"
# Panoptic world (y down, cm) -> VoxelPose world (z up): X_vp = M^T X_pan (both mm), see data SOURCES.
M = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


def _points(n: int = 50, seed: int = 0) -> torch.Tensor:
    rng = np.random.default_rng(seed)
    return torch.from_numpy(rng.uniform([-1500, -1500, 0], [1500, 1500, 2000], size=(n, 3)))  # world mm


def _pixels(cam: Camera, points: torch.Tensor) -> np.ndarray:
    return project(cam, points)[0].numpy()


def _assert_same_projection(a: list[Camera] | tuple[Camera, ...], b, points=None, atol=1e-6) -> None:
    points = _points() if points is None else points
    assert [c.name for c in a] == [c.name for c in b]
    for ca, cb in zip(a, b, strict=True):
        np.testing.assert_allclose(_pixels(ca, points), _pixels(cb, points), atol=atol)


def test_voxelpose_round_trip_keeps_projection(tmp_path):
    rig = ring_rig()
    save_calibration(tmp_path / "calibration.json", rig)
    calib = load_calibration(tmp_path / "calibration.json")
    assert calib.format == "voxelpose" and calib.source_units == "mm" and calib.up_axis == "+z"
    _assert_same_projection(rig, calib.cameras)
    assert [c.image_size for c in calib.cameras] == [(640, 480)] * 4  # inferred from the principal points
    assert calib.inferred_image_size == frozenset("0123")


def test_toml_and_4d_association_project_like_voxelpose(tmp_path):
    rig = ring_rig()
    save_calibration(tmp_path / "rig.toml", rig, format="toml")
    save_calibration(tmp_path / "rig.json", rig, format="4d-association")
    toml, assoc = load_calibration(tmp_path / "rig.toml"), load_calibration(tmp_path / "rig.json")
    assert (toml.format, toml.source_units) == ("toml", "m")
    assert (assoc.format, assoc.source_units) == ("4d-association", "m")
    _assert_same_projection(rig, toml.cameras, atol=1e-4)
    _assert_same_projection(rig, assoc.cameras, atol=1e-6)
    assert toml.cameras[0].image_size == (640, 480) and not toml.inferred_image_size


def test_toml_in_mm_is_recognised_by_the_rig_size(tmp_path):
    rig = ring_rig()
    save_calibration(tmp_path / "a.toml", rig, format="toml")
    text = (tmp_path / "a.toml").read_text()
    # Rewrite the translations in mm, as anipose writes them for a board measured in mm.
    lines = []
    for line in text.splitlines():
        if line.startswith("translation"):
            values = [float(v) * 1000 for v in line.split("[")[1].rstrip("]").split(",")]
            line = "translation = [ " + ", ".join(map(repr, values)) + "]"
        lines.append(line)
    (tmp_path / "a.toml").write_text("\n".join(lines))
    calib = load_calibration(tmp_path / "a.toml")
    assert calib.source_units == "mm"
    _assert_same_projection(rig, calib.cameras, atol=1e-4)


@pytest.mark.parametrize("rotation", ["Rot", "R"])
def test_opencv_yml_pair_projects_like_the_rig(tmp_path, rotation):
    rig = ring_rig()
    intri = cv2.FileStorage(str(tmp_path / "intri.yml"), cv2.FILE_STORAGE_WRITE)
    extri = cv2.FileStorage(str(tmp_path / "extri.yml"), cv2.FILE_STORAGE_WRITE)
    for fs in (intri, extri):
        fs.startWriteStruct("names", cv2.FileNode_SEQ)
        for cam in rig:
            fs.write("", cam.name)
        fs.endWriteStruct()
    for cam in rig:
        intri.write(f"K_{cam.name}", cam.K)
        intri.write(f"dist_{cam.name}", cam.dist.reshape(1, 5))
        R = cam.R if rotation == "Rot" else cv2.Rodrigues(cam.R)[0]
        extri.write(f"{rotation}_{cam.name}", R)
        extri.write(f"T_{cam.name}", (cam.t / 1000).reshape(3, 1))  # EasyMocap: metres
    intri.release()
    extri.release()
    for path in (tmp_path / "intri.yml", tmp_path / "extri.yml", tmp_path):
        calib = load_calibration(path)
        assert calib.format == "opencv" and calib.source_units == "m"
        _assert_same_projection(rig, calib.cameras, atol=1e-6)


def test_panoptic_file_is_scaled_from_cm_and_reports_y_down(tmp_path):
    rig = ring_rig()
    entries = []
    for cam in rig:
        R_pan = cam.R @ M.T  # R_vp = R_pan M
        entries.append(
            {
                "name": f"00_{int(cam.name):02d}",
                "type": "hd",
                "resolution": list(cam.image_size),
                "K": cam.K.tolist(),
                "distCoef": cam.dist.tolist(),
                "R": R_pan.tolist(),
                "t": (cam.t / 10).reshape(3, 1).tolist(),  # cm
            }
        )
    entries.append({**entries[0], "name": "01_01", "type": "vga", "resolution": [640, 480]})
    (tmp_path / "calibration.json").write_text(json.dumps({"calibDataSource": "test", "cameras": entries}))
    calib = load_calibration(tmp_path / "calibration.json")
    assert calib.format == "panoptic" and calib.source_units == "cm" and calib.up_axis == "-y"
    assert calib.names == ("00_00", "00_01", "00_02", "00_03")  # HD only by default
    points_vp = _points()
    points_pan = points_vp @ torch.from_numpy(M).T  # X_pan = M X_vp, mm
    for vp, pan in zip(rig, calib.cameras, strict=True):
        np.testing.assert_allclose(_pixels(vp, points_vp), _pixels(pan, points_pan), atol=1e-6)
    picked = load_calibration(tmp_path / "calibration.json", cameras=["01_01", "00_02"])
    assert picked.names == ("01_01", "00_02")


def test_wrapped_voxelpose_list_names_cameras_by_position(tmp_path):
    rig = ring_rig(3)
    save_calibration(tmp_path / "plain.json", rig)
    entries = list(json.loads((tmp_path / "plain.json").read_text()).values())
    (tmp_path / "wrapped.json").write_text(json.dumps({"customized_sequence": entries}))
    calib = load_calibration(tmp_path / "wrapped.json")
    assert calib.names == ("0", "1", "2")
    _assert_same_projection(rig, calib.cameras)


def test_shelf_fixture_reads_five_upright_cameras():
    calib = load_calibration(FIXTURES / "shelf_calibration.json")
    assert calib.names == ("0", "1", "2", "3", "4") and calib.up_axis == "+z"
    assert all(c.image_size == (1032, 776) for c in calib.cameras)  # Shelf's real size, from principal points
    # Camera 0's centre is the file's T, in mm (its R has 6 digits, so only to 0.01 mm).
    np.testing.assert_allclose(calib.cameras[0].center, [-1586.4496, -2109.4691, 1104.2098], atol=0.01)


def test_qualisys_demo_matches_pose2sims_reading_rules():
    path = FIXTURES / "pose2sim_multiperson_calib.qca.txt"
    calib = load_calibration(path)
    assert calib.format == "qualisys" and calib.names == ("cam01", "cam02", "cam03", "cam04")
    assert calib.up_axis == "+z" and all(c.image_size == (1088, 1920) for c in calib.cameras)
    # Pose2Sim's steps written out: rotation by columns, world_to_camera_persp, then rotate_cam(ang_x=pi).
    import xml.etree.ElementTree as ET

    tag = ET.parse(path).getroot().findall("cameras/camera")[1]
    tr, intr = tag.find("transform"), tag.find("intrinsic")
    r = np.array([float(tr.get(f"r{i}{j}")) for i in (1, 2, 3) for j in (1, 2, 3)]).reshape(3, 3).T
    T = np.array([float(tr.get(k)) for k in "xyz"]) / 1000
    r, t = r.T, -r.T @ T
    flip = np.diag([1.0, -1.0, -1.0])
    r, t = flip @ r, flip @ t
    cam = calib.cameras[1]
    np.testing.assert_allclose(cam.R, r, atol=1e-12)
    np.testing.assert_allclose(cam.t, t * 1000, atol=1e-9)
    assert cam.K[0, 0] == pytest.approx(float(intr.get("focalLengthU")) / 64)
    assert cam.K[1, 2] == pytest.approx(float(intr.get("centerPointV")) / 64)
    # The demo's people stand around the origin: a point 1 m up projects inside every image.
    for c in calib.cameras:
        u, v = _pixels(c, torch.tensor([[0.0, 0.0, 1000.0]], dtype=torch.float64))[0]
        assert 0 <= u < 1088 and 0 <= v < 1920


@pytest.mark.skipif(not (SHARED / "panoptic_demo").exists(), reason="shared data not present")
def test_real_panoptic_rig_round_trips_through_voxelpose(tmp_path):
    pan = load_calibration(SHARED / "panoptic_demo" / "camera_parameters.json", cameras=["00_03", "00_06", "00_12"])
    assert pan.source_units == "cm" and pan.up_axis == "-y" and pan.cameras[0].image_size == (1920, 1080)
    converted = [
        Camera(c.name, c.K, c.R @ M, c.t, c.image_size, dist=c.dist) for c in pan.cameras
    ]  # the same cameras in a z-up world
    save_calibration(tmp_path / "vp.json", converted)
    vp = load_calibration(tmp_path / "vp.json")
    assert vp.up_axis == "+z" and vp.cameras[0].image_size == (1920, 1080)
    points_vp = _points()
    points_pan = points_vp @ torch.from_numpy(M).T
    for a, b in zip(pan.cameras, vp.cameras, strict=True):
        np.testing.assert_allclose(_pixels(a, points_pan), _pixels(b, points_vp), atol=1e-6)


@pytest.mark.skipif(not (SHARED / "pizza_demo").exists(), reason="shared data not present")
def test_real_wrapped_voxelpose_and_campus_files_load():
    pizza = load_calibration(SHARED / "pizza_demo" / "calibration.json")
    assert pizza.names == ("0", "1", "2", "3", "4") and pizza.cameras[0].image_size == (1920, 1080)
    assert pizza.cameras[0].dist[0] == pytest.approx(-0.281728)
    campus = load_calibration(SHARED / "calibrations" / "calibration_campus.json")
    assert campus.names == ("0", "1", "2") and campus.cameras[0].image_size == (360, 288)


# --- errors ------------------------------------------------------------------------------------------


def _error(path: Path, **kwargs) -> str:
    with pytest.raises(VoxelTrackError) as info:
        load_calibration(path, **kwargs)
    message = str(info.value)
    assert "\n" not in message and message.startswith(str(path))
    return message


def test_unknown_json_names_the_known_formats(tmp_path):
    (tmp_path / "calibration.json").write_text(json.dumps({"a": {"focal": 3}}))
    message = _error(tmp_path / "calibration.json")
    assert "not a known calibration format" in message and "VoxelPose" in message and "Panoptic" in message


def test_malformed_json_says_where(tmp_path):
    (tmp_path / "calibration.json").write_text('{"0": {"R": [1, 2,\n ]}')
    assert "malformed JSON at line 2" in _error(tmp_path / "calibration.json")


def test_bad_fields_name_the_camera(tmp_path):
    save_calibration(tmp_path / "c.json", ring_rig(2))
    data = json.loads((tmp_path / "c.json").read_text())
    data["1"]["R"] = [[1, 0, 0], [0, 1, 0], [0, 0, 2]]
    (tmp_path / "c.json").write_text(json.dumps(data))
    assert "camera '1': R is not a rotation" in _error(tmp_path / "c.json")
    data["1"]["T"] = [1, 2]
    (tmp_path / "c.json").write_text(json.dumps(data))
    assert "camera '1': T has 2 numbers, expected 3" in _error(tmp_path / "c.json")
    del data["1"]["fx"]
    (tmp_path / "c.json").write_text(json.dumps({"sequence": data}))  # wrapped, too
    assert "camera '1': missing field 'fx'" in _error(tmp_path / "c.json")


def test_asking_for_a_missing_camera_lists_the_cameras(tmp_path):
    save_calibration(tmp_path / "c.json", ring_rig(2))
    message = _error(tmp_path / "c.json", cameras=["0", "7"])
    assert "'7'" in message and "cameras: 0, 1" in message


def test_missing_extri_is_reported(tmp_path):
    (tmp_path / "intri.yml").write_text("%YAML:1.0\n---\nnames: [ '0' ]\n")
    assert "extri.yml is missing" in _error(tmp_path / "intri.yml")


def test_missing_file_is_reported(tmp_path):
    assert "not found" in _error(tmp_path / "nope.json")

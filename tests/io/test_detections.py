from __future__ import annotations

import json
import pickle
from pathlib import Path

import numpy as np
import pytest

from tests.io.rig_fixtures import SHARED, write_detections
from voxeltrack.errors import VoxelTrackError
from voxeltrack.io.detections import (
    Detections,
    FrameDetections,
    load_coco_results,
    load_detections,
    load_openpose_folder,
    save_detections,
)
from voxeltrack.skeleton import LAYOUT_JOINTS, J


def _person(layout: str, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    k = len(LAYOUT_JOINTS[layout])
    return np.concatenate([rng.uniform([50, 50], [600, 400], size=(k, 2)), rng.uniform(0.3, 1, (k, 1))], axis=1)


def _error(fn, *args, **kwargs) -> str:
    with pytest.raises(VoxelTrackError) as info:
        fn(*args, **kwargs)
    message = str(info.value)
    assert "\n" not in message
    return message


@pytest.mark.parametrize("layout", ["coco17", "coco18", "body25", "panoptic15"])
def test_native_people_are_converted_to_the_15_joints(tmp_path, layout):
    person = _person(layout)
    frames = [{"frame": 4, "people": [{"keypoints": person.tolist()}, {"keypoints": person.tolist()}]}]
    write_detections(tmp_path / "cam.json", layout=layout, frames=frames)
    det = load_detections(tmp_path / "cam.json")
    assert det.camera == "cam" and det.image_size == (640, 480) and list(det.frames) == [4]
    people = det.frames[4].people
    assert people.shape == (2, 15, 3)
    names = LAYOUT_JOINTS[layout]
    np.testing.assert_allclose(people[0, J["l_wrist"]], person[names.index("l_wrist")])
    if "neck" not in names:  # COCO-17: the neck is the shoulders' mean, scored by the lower one
        ls, rs = person[names.index("l_shoulder")], person[names.index("r_shoulder")]
        np.testing.assert_allclose(people[0, J["neck"], :2], (ls[:2] + rs[:2]) / 2)
        assert people[0, J["neck"], 2] == min(ls[2], rs[2])


def test_native_candidates_and_people_may_share_a_frame(tmp_path):
    cands = [[[10.0 + j, 20.0, 0.5]] * (j % 3) for j in range(25)]  # some joints without peaks
    frames = [{"frame": 0, "candidates": cands, "people": [{"keypoints": _person("body25").tolist()}]}]
    write_detections(tmp_path / "0.json", layout="body25", frames=frames)
    fd = load_detections(tmp_path / "0.json").frames[0]
    assert len(fd.candidates) == 15 and fd.people.shape == (1, 15, 3)
    body25 = LAYOUT_JOINTS["body25"]
    assert len(fd.candidates[J["r_knee"]]) == body25.index("r_knee") % 3
    peaks = fd.joint_peaks()
    assert len(peaks[J["r_knee"]]) == len(fd.candidates[J["r_knee"]]) + 1


def test_save_then_load_gives_the_same_detections(tmp_path):
    cands = [np.array([[1.0 + j, 2.0, 0.25]]) for j in range(15)]
    people = np.stack([_person("panoptic15", 1), _person("panoptic15", 2)])
    det = Detections("7", (640, 480), {0: FrameDetections(people=people, candidates=cands), 3: FrameDetections()})
    save_detections(tmp_path / "7.json", det)
    back = load_detections(tmp_path / "7.json")
    assert back.camera == "7" and back.image_size == (640, 480) and sorted(back.frames) == [0, 3]
    np.testing.assert_allclose(back.frames[0].people, people, atol=1e-3)
    np.testing.assert_allclose(np.concatenate(back.frames[0].candidates), np.concatenate(cands), atol=1e-3)
    assert back.frames[3].people.shape == (0, 15, 3)
    assert json.loads((tmp_path / "7.json").read_text())["layout"] == "panoptic15"


def _openpose_file(path: Path, people: list[np.ndarray]) -> None:
    doc = {
        "version": 1.3,
        "people": [
            {"person_id": [-1], "pose_keypoints_2d": p.reshape(-1).tolist(), "face_keypoints_2d": []} for p in people
        ],
    }
    path.write_text(json.dumps(doc))


def test_openpose_folder_numbers_frames_from_file_names(tmp_path):
    body = _person("body25")
    _openpose_file(tmp_path / "clip_000000000010_keypoints.json", [body])
    _openpose_file(tmp_path / "clip_000000000012_keypoints.json", [body, body])
    _openpose_file(tmp_path / "clip_000000000011_keypoints.json", [])
    det = load_openpose_folder(tmp_path, image_size=(640, 480), camera="c")
    assert sorted(det.frames) == [0, 2]  # 10 -> 0; frame 1 had nobody
    assert det.frames[2].people.shape == (2, 15, 3)
    np.testing.assert_allclose(det.frames[0].people[0, J["mid_hip"]], body[LAYOUT_JOINTS["body25"].index("mid_hip")])


def test_openpose_coco18_is_recognised_by_length(tmp_path):
    _openpose_file(tmp_path / "a_keypoints.json", [_person("coco18")])
    _openpose_file(tmp_path / "b_keypoints.json", [_person("coco18")])
    det = load_openpose_folder(tmp_path, image_size=(640, 480))
    assert sorted(det.frames) == [0, 1]  # no digits in the names: sort order


def test_openpose_wrong_length_is_named(tmp_path):
    (tmp_path / "x_0_keypoints.json").write_text(json.dumps({"people": [{"pose_keypoints_2d": [1.0] * 60}]}))
    message = _error(load_openpose_folder, tmp_path, image_size=(640, 480))
    assert "x_0_keypoints.json" in message and "60 numbers" in message and "BODY_25" in message


def test_coco_results_map_image_ids_to_frames(tmp_path):
    person = _person("coco17")
    results = [
        {"image_id": 101, "category_id": 1, "keypoints": person.reshape(-1).tolist(), "score": 0.9},
        {"image_id": 103, "category_id": 1, "keypoints": person.reshape(-1).tolist(), "score": 0.2},
        {"image_id": 103, "category_id": 1, "keypoints": person.reshape(-1).tolist(), "score": 0.8},
    ]
    (tmp_path / "r.json").write_text(json.dumps(results))
    det = load_coco_results(tmp_path / "r.json", image_size=(640, 480), frame_of_image={101: 0, 103: 1}, min_score=0.5)
    assert sorted(det.frames) == [0, 1] and det.frames[1].people.shape == (1, 15, 3)
    assert sorted(load_coco_results(tmp_path / "r.json", image_size=(640, 480)).frames) == [101, 103]
    message = _error(load_coco_results, tmp_path / "r.json", image_size=(640, 480), frame_of_image={101: 0})
    assert "image_id 103" in message


@pytest.mark.parametrize(
    ("doc", "expected"),
    [
        ({"layout": "coco17", "image_size": [640, 480], "frames": []}, "missing field 'format'"),
        ({"format": "voxeltrack.detections/1", "layout": "coco", "image_size": [640, 480], "frames": []},
         "unknown layout 'coco'; valid layouts: panoptic15, coco17, coco18, body25"),
        ({"format": "voxeltrack.detections/1", "layout": "coco17", "frames": []},
         "missing field 'image_size'"),
        ({"format": "voxeltrack.detections/1", "layout": "coco17", "image_size": [640, 480],
          "frames": [{"frame": 0, "people": [{"keypoints": [[1, 2, 1]] * 18}]}]},
         "frame 0: people[0].keypoints: 18 joints, the layout has 17"),
        ({"format": "voxeltrack.detections/1", "layout": "coco17", "image_size": [640, 480],
          "frames": [{"frame": 0, "candidates": [[]] * 16}]}, "one list per joint of coco17 (17), got 16"),
        ({"format": "voxeltrack.detections/1", "layout": "coco17", "image_size": [640, 480],
          "frames": [{"people": []}]}, "frames[0]: missing field 'frame'"),
        ({"format": "voxeltrack.detections/1", "layout": "coco17", "image_size": [640, 480],
          "frames": [{"frame": 1}, {"frame": 1}]}, "frame 1 appears twice"),
    ],
)  # fmt: skip
def test_bad_native_files_say_what_is_wrong(tmp_path, doc, expected):
    (tmp_path / "d.json").write_text(json.dumps(doc))
    message = _error(load_detections, tmp_path / "d.json")
    assert message.startswith(str(tmp_path / "d.json")) and expected in message


def test_malformed_json_says_where(tmp_path):
    (tmp_path / "d.json").write_text('{"format": "voxeltrack.detections/1",\n "frames": [}')
    assert "malformed JSON at line 2" in _error(load_detections, tmp_path / "d.json")


def test_points_far_outside_the_image_are_counted_with_their_frame(tmp_path):
    person = _person("coco17")
    far = person.copy()
    far[:3, 0] += 5000  # e.g. detections made on a 4K copy of the video
    frames = [
        {"frame": 0, "people": [{"keypoints": person.tolist()}]},
        {"frame": 5, "people": [{"keypoints": far.tolist()}]},
    ]
    write_detections(tmp_path / "d.json", frames=frames)
    message = _error(load_detections, tmp_path / "d.json")
    assert "3 of 34 detected points lie far outside the 640x480 image (first in frame 5" in message


def test_normalised_coordinates_are_refused(tmp_path):
    person = _person("coco17")
    person[:, :2] /= 1000
    write_detections(tmp_path / "d.json", frames=[{"frame": 0, "people": [{"keypoints": person.tolist()}]}])
    assert "look normalised" in _error(load_detections, tmp_path / "d.json")


@pytest.mark.skipif(not (SHARED / "fixtures" / "shelf_3frames").exists(), reason="shared data not present")
def test_real_shelf_detections_read_in_native_form(tmp_path):
    with open(SHARED / "fixtures" / "shelf_3frames" / "pred_shelf_maskrcnn_hrnet_coco.pkl", "rb") as f:
        preds = pickle.load(f)  # "{cam}_{frame}" -> [{"pred": (17, 3) COCO x, y, score}]
    frames = [
        {
            "frame": frame,
            "people": [{"keypoints": np.asarray(p["pred"]).tolist()} for p in preds[f"0_{frame}"]],
        }
        for frame in range(3)
    ]
    write_detections(tmp_path / "0.json", size=(1032, 776), frames=frames)
    det = load_detections(tmp_path / "0.json")
    assert [len(det.frames[f].people) for f in range(3)] == [len(preds[f"0_{f}"]) for f in range(3)]
    people = det.frames[0].people
    assert np.all(people[..., 0] > -1) and np.all(people[..., 0] < 1032)
    # Real people stand upright in the image: the neck above the hips above the ankles.
    assert np.all(people[:, J["neck"], 1] < people[:, J["mid_hip"], 1])
    assert np.all(people[:, J["mid_hip"], 1] < people[:, J["l_ankle"], 1])

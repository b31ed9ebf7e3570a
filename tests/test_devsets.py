"""Development sets: realistic detector failures, close groups, and the detections a scene carries."""

from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from voxeltrack.coverage import fit_space
from voxeltrack.estimate import apply_root_rule
from voxeltrack.heatmaps import frame_heatmaps
from voxeltrack.io.calibration import load_calibration, save_calibration
from voxeltrack.io.detections import Detections, save_detections, ungrouped
from voxeltrack.io.session import load_session
from voxeltrack.pipeline import detection_heatmaps
from voxeltrack.skeleton import NUM_JOINTS, ROOT, J
from voxeltrack.training.synthetic import Corruption, Placement, corrupt, make_scene, sample_poses

FIXTURE = Path(__file__).parent / "fixtures" / "shelf_calibration.json"


def _shelf():
    cams = [replace(c, image_size=(1032, 776)) for c in load_calibration(FIXTURE).cameras]
    return cams, fit_space(cams)[0]


def _occluded_pair():
    """View 0: person 0 (3 m away) stands in front of person 1 (6 m), whose middle joints it covers."""
    pixels = np.zeros((1, 2, 15, 2))
    pixels[0, 0, :, 0] = np.linspace(100, 300, 15)
    pixels[0, 0, :, 1] = np.linspace(100, 500, 15)
    pixels[0, 1, :, 0] = np.linspace(180, 600, 15)
    pixels[0, 1, :, 1] = 300.0
    depth = np.stack([np.full(15, 3000.0), np.full(15, 6000.0)])[None]
    return pixels, depth, np.ones((1, 2, 15), dtype=bool)


def _corrupt(c: Corruption, pixels, depth, in_view, width: float = 1920.0, seed: int = 3):
    V = pixels.shape[0]
    sizes = np.tile([width, width * 9 / 16], (V, 1))
    return corrupt(
        np.random.default_rng(seed), c, pixels, depth, in_view, image_sizes=sizes, heatmap_scale=np.full((V, 2), 4.0)
    )


def test_a_hidden_joint_is_reported_at_the_nearer_persons_same_joint():
    pixels, depth, in_view = _occluded_pair()
    det = _corrupt(replace(Corruption.clean(), take_nearer=1.0), pixels, depth, in_view)
    behind = (pixels[0, 1, :, 0] >= 130) & (pixels[0, 1, :, 0] <= 270)  # inside the front person's narrowed box
    np.testing.assert_array_equal(det.taken[0, 1], behind)
    assert not det.taken[0, 0].any()  # nobody hides the front person
    np.testing.assert_array_equal(det.keypoints[0, 1, behind, :2], pixels[0, 0, behind])
    np.testing.assert_array_equal(det.keypoints[0, 1, ~behind, :2], pixels[0, 1, ~behind])


def test_a_joint_near_the_nearer_persons_same_joint_is_confused_within_the_radius_only():
    pixels, depth, in_view = _occluded_pair()
    pixels[0, 1] = pixels[0, 0] + np.array([400.0, 0.0])  # no box overlap: side by side
    pixels[0, 1, J["r_ankle"]] = pixels[0, 0, J["r_ankle"]] + np.array([10.0, 0.0])  # 10 px off, outside the box
    near = _corrupt(
        replace(Corruption.clean(), take_nearer=1.0, confusion_radius=15.0, pixel_unit="image"), pixels, depth, in_view
    )
    far = _corrupt(
        replace(Corruption.clean(), take_nearer=1.0, confusion_radius=5.0, pixel_unit="image"), pixels, depth, in_view
    )
    assert near.taken[0, 1].tolist() == [j == J["r_ankle"] for j in range(NUM_JOINTS)]
    assert not far.taken.any()


def test_keypoint_noise_in_image_pixels_scales_with_the_image_width():
    rng = np.random.default_rng(0)
    pixels = rng.uniform(100, 800, (2, 20, 15, 2))
    depth = np.full((2, 20, 15), 4000.0)
    in_view = np.ones((2, 20, 15), dtype=bool)
    c = replace(Corruption.clean(), pixel_unit="image", pixel_noise=3.0)
    sizes = np.array([[1920.0, 1080.0], [960.0, 540.0]])
    det = corrupt(rng, c, pixels, depth, in_view, image_sizes=sizes, heatmap_scale=np.full((2, 2), 4.0))
    std = (det.keypoints[..., :2] - pixels).reshape(2, -1).std(axis=1)
    assert abs(std[0] - 3.0) < 0.3 and abs(std[1] - 1.5) < 0.15


def test_double_detections_are_ungrouped_peaks_beside_a_keypoint():
    rng = np.random.default_rng(1)
    pixels = rng.uniform(100, 800, (1, 4, 15, 2))
    depth = np.full((1, 4, 15), 4000.0)
    c = replace(Corruption.clean(), pixel_unit="image", double_detection=1.0, double_offset=(5.0, 40.0))
    det = _corrupt(c, pixels, depth, np.ones((1, 4, 15), dtype=bool))
    assert len(det.false_blobs) == 4 * 15
    joint = det.false_blobs[:, 1].astype(int)
    gap = np.linalg.norm(det.false_blobs[:, None, 2:4] - pixels[0][:, joint].transpose(1, 0, 2), axis=-1).min(1)
    assert np.all((gap >= 5.0 - 1e-6) & (gap <= 40.0 + 1e-6))
    assert np.all(det.false_blobs[:, 4] < 1.0)


def test_lower_leg_dropout_misses_ankles_and_sometimes_knees():
    rng = np.random.default_rng(2)
    pixels = rng.uniform(100, 800, (3, 30, 15, 2))
    det = _corrupt(
        replace(Corruption.clean(), lower_leg_dropout=1.0),
        pixels,
        np.full((3, 30, 15), 4e3),
        np.ones((3, 30, 15), bool),
    )
    score = det.keypoints[..., 2]
    assert np.all(score[..., [J["l_ankle"], J["r_ankle"]]] == 0)
    knees = score[..., J["l_knee"]] == 0
    assert 0.2 < knees.mean() < 0.8
    assert np.all(score[..., [J["neck"], J["l_hip"], J["r_wrist"]]] == 1.0)


def test_people_seen_from_behind_get_left_and_right_swapped():
    rng = np.random.default_rng(4)
    pixels = rng.uniform(100, 800, (1, 2, 15, 2))
    depth = np.full((1, 2, 15), 4000.0)
    depth[0, 0, J["nose"]] = 4200.0  # person 0 faces away, person 1 faces the camera
    depth[0, 1, J["nose"]] = 3800.0
    det = _corrupt(replace(Corruption.clean(), back_swap=1.0), pixels, depth, np.ones((1, 2, 15), bool))
    np.testing.assert_array_equal(det.keypoints[0, 0, J["l_wrist"], :2], pixels[0, 0, J["r_wrist"]])
    np.testing.assert_array_equal(det.keypoints[0, 1, J["l_wrist"], :2], pixels[0, 1, J["l_wrist"]])


def test_close_groups_stand_within_reach_of_a_neighbour_and_often_face_them():
    cams, space = _shelf()
    rng = np.random.default_rng(5)
    near, facing, pairs = 0, 0, 0
    for _ in range(8):
        scene = make_scene(
            rng, cams, space, num_people=3, corruption=Corruption.clean(), placement=Placement.close_groups()
        )
        roots = scene.poses[:, ROOT, :2]
        gaps = np.linalg.norm(roots[:, None] - roots[None], axis=-1) + np.eye(len(roots)) * 1e9
        near += int(np.all(gaps.min(axis=1) <= 1200.0 + 1e-6))
        for p in range(len(roots)):
            q = int(np.argmin(gaps[p]))
            left = scene.poses[p, J["l_hip"], :2] - scene.poses[p, J["r_hip"], :2]
            forward = np.array([left[1], -left[0]]) / np.linalg.norm(left)
            to_q = (roots[q] - roots[p]) / np.linalg.norm(roots[q] - roots[p])
            facing += int(forward @ to_q > np.cos(np.radians(45)))
            pairs += 1
    assert near == 8
    assert facing / pairs > 0.35  # a random heading faces the neighbour a quarter of the time


def test_scene_detections_group_each_detected_person_and_render_to_its_heatmaps():
    cams, space = _shelf()
    scene = make_scene(
        np.random.default_rng(6),
        cams,
        space,
        num_people=3,
        corruption=Corruption.realistic(),
        placement=Placement.close_groups(),
        render="detections",
    )
    assert len(scene.detections) == len(cams)
    for view in scene.detections:
        assert view.people.shape[1:] == (NUM_JOINTS, 3) and len(view.people) <= len(scene.poses)
        assert np.all((view.people[..., 2] > 0).any(axis=1))  # no row for a person the view missed
    size = (int(scene.heatmaps.shape[-1]), int(scene.heatmaps.shape[-2]))
    torch.testing.assert_close(frame_heatmaps(cams, scene.detections, size), scene.heatmaps)
    # The bottom-up input: the same peaks, no grouping, the same heatmaps.
    flat = [ungrouped(v) for v in scene.detections]
    assert all(len(v.people) == 0 for v in flat)
    assert sum(len(c) for v in flat for c in v.candidates) == sum(
        int((v.people[..., 2] > 0).sum()) + sum(len(c) for c in v.candidates) for v in scene.detections
    )
    torch.testing.assert_close(frame_heatmaps(cams, flat, size), scene.heatmaps)


def test_frame_heatmaps_are_what_a_detections_run_renders(tmp_path):
    cams, space = _shelf()
    rng = np.random.default_rng(7)
    poses = sample_poses(rng, 3)
    scene = make_scene(
        rng, cams, space, num_people=3, corruption=Corruption.realistic(), poses=poses, render="detections"
    )
    save_calibration(tmp_path / "calibration.json", cams, format="4d-association")
    for cam, view in zip(cams, scene.detections, strict=True):
        save_detections(tmp_path / "detections" / f"{cam.name}.json", Detections(cam.name, cam.image_size, {0: view}))
    session = load_session(tmp_path)
    assert session.detections is not None
    item = next(iter(detection_heatmaps(session.cameras, session.detections, range(session.num_frames))))
    size = (int(item.heatmaps.shape[-1]), int(item.heatmaps.shape[-2]))
    ours = apply_root_rule(frame_heatmaps(session.cameras, scene.detections, size))
    assert (int(scene.heatmaps.shape[-1]), int(scene.heatmaps.shape[-2])) == size
    torch.testing.assert_close(item.heatmaps, ours, atol=2e-3, rtol=0)  # the file keeps 3 decimals


def test_people_rows_come_in_a_random_order_and_name_their_true_person():
    cams, space = _shelf()
    rng = np.random.default_rng(8)
    orders = []
    for _ in range(4):
        scene = make_scene(rng, cams, space, num_people=4, corruption=Corruption.clean(), placement=Placement())
        for v, (view, owner) in enumerate(zip(scene.detections, scene.row_person, strict=True)):
            visible = np.flatnonzero(scene.in_view[v].any(axis=1))
            assert sorted(owner.tolist()) == visible.tolist()
            np.testing.assert_allclose(view.people[:, :, :2], scene.pixels[v, owner])
            orders.append(owner.tolist() == sorted(owner.tolist()))
    assert not all(orders)


def test_a_set_in_coco17_has_the_neck_and_mid_hip_a_coco_detector_implies():
    from voxeltrack.bench.devsets import DevSet, in_layout

    cams, space = _shelf()
    scene = make_scene(
        np.random.default_rng(8), cams, space, num_people=2, corruption=Corruption.default(), render="detections"
    )
    coco = in_layout(DevSet("x", tuple(cams), space, (scene,)), "coco17", "x, COCO-17").scenes[0]
    np.testing.assert_array_equal(coco.poses, scene.poses)
    for before, after in zip(scene.detections, coco.detections, strict=True):
        for joint, (a, b) in (("neck", ("l_shoulder", "r_shoulder")), ("mid_hip", ("l_hip", "r_hip"))):
            mean = 0.5 * (before.people[:, J[a], :2] + before.people[:, J[b], :2])
            np.testing.assert_allclose(after.people[:, J[joint], :2], mean)
            np.testing.assert_allclose(
                after.people[:, J[joint], 2], np.minimum(before.people[:, J[a], 2], before.people[:, J[b], 2])
            )
        others = [j for j in range(NUM_JOINTS) if j not in (J["neck"], J["mid_hip"])]
        np.testing.assert_array_equal(after.people[:, others], before.people[:, others])
    size = (int(scene.heatmaps.shape[-1]), int(scene.heatmaps.shape[-2]))
    assert torch.equal(coco.heatmaps, frame_heatmaps(cams, coco.detections, size))
    assert not torch.equal(coco.heatmaps, scene.heatmaps)

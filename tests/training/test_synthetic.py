from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from voxeltrack.camera import Camera, look_at, project, to_heatmap_pixels
from voxeltrack.heatmaps import heatmap_size_for
from voxeltrack.skeleton import BONES, FLIP, JOINTS, ROOT, J, bone_lengths
from voxeltrack.training.synthetic import (
    ACTIVITIES,
    Corruption,
    Placement,
    RigArrays,
    corrupt,
    floor_space,
    frame_detections,
    hidden_joints,
    make_scene,
    panoptic_to_z_up,
    random_rig,
    real_rigs,
    sample_motions,
    sample_poses,
    self_hidden_joints,
)
from voxeltrack.training.synthetic.bodies import BONE_MM, CHILD_SCALE_RANGE, SCALE_RANGE
from voxeltrack.training.synthetic.cameras import IMAGE_SIZES

SHARED = Path(__file__).resolve().parents[2] / ".." / "shared"

# The nominal length of every skeleton bone in terms of the body model's segments, mm.
_NOMINAL = {
    ("neck", "nose"): BONE_MM["head"],
    ("neck", "mid_hip"): BONE_MM["spine"],
    ("neck", "l_shoulder"): np.hypot(BONE_MM["shoulder_half"], 0.06 * BONE_MM["spine"]),
    ("l_shoulder", "l_elbow"): BONE_MM["upper_arm"],
    ("l_elbow", "l_wrist"): BONE_MM["forearm"],
    ("mid_hip", "l_hip"): BONE_MM["hip_half"],
    ("l_hip", "l_knee"): BONE_MM["thigh"],
    ("l_knee", "l_ankle"): BONE_MM["shin"],
}


def _nominal(a: int, b: int) -> float:
    key = (JOINTS[a].replace("r_", "l_"), JOINTS[b].replace("r_", "l_"))
    return _NOMINAL[key]


def _two_camera_rig() -> list[Camera]:
    """Two cameras of different image sizes looking at a 6 x 6 m space from two sides."""
    a = look_at(
        "a",
        np.array([5000.0, -4000.0, 2500.0]),
        np.array([0.0, 0.0, 900.0]),
        focal=900.0,
        image_size=(1032, 776),
    )
    b = look_at(
        "b",
        np.array([-4500.0, -4500.0, 3000.0]),
        np.array([0.0, 0.0, 900.0]),
        focal=1500.0,
        image_size=(1920, 1080),
    )
    return [a, replace(b, dist=np.array([-0.05, 0.01, 0.0, 0.0, 0.0]))]


def _angle(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Flexion at b in degrees: 0 for a straight a-b-c chain."""
    u, v = b - a, c - b
    cos = np.sum(u * v, -1) / np.linalg.norm(u, axis=-1) / np.linalg.norm(v, axis=-1)
    return np.degrees(np.arccos(np.clip(cos, -1, 1)))


@pytest.mark.parametrize("activity", ACTIVITIES)
def test_bone_lengths_are_anthropometric_for_every_activity(activity):
    poses = sample_poses(np.random.default_rng(0), 300, activities=activity)
    lengths = bone_lengths(poses)  # (n, bones)
    nominal = np.array([_nominal(a, b) for a, b in BONES])
    ratio = lengths / nominal
    assert ratio.min() >= CHILD_SCALE_RANGE[0] * 0.92 - 1e-9
    assert ratio.max() <= SCALE_RANGE[1] * 1.08 * 1.001
    assert np.median(ratio) == pytest.approx(1.0, abs=0.05)
    left = [i for i, (a, b) in enumerate(BONES) if JOINTS[b].startswith("l_")]
    right = [BONES.index((FLIP[BONES[i][0]], FLIP[BONES[i][1]])) for i in left]
    np.testing.assert_allclose(lengths[:, left], lengths[:, right], rtol=1e-9)


@pytest.mark.parametrize("activity", ACTIVITIES)
def test_feet_are_on_the_floor_and_the_root_is_centred(activity):
    poses = sample_poses(np.random.default_rng(1), 300, activities=activity)
    ankles = poses[:, [J["l_ankle"], J["r_ankle"]], 2].min(axis=1)
    assert np.all(ankles >= 40 - 1e-9)
    assert np.mean(ankles <= 80 + 1e-9) > 0.97  # the rest were lifted so that no hand goes through the floor
    assert poses[..., 2].min() >= 20 - 1e-9
    np.testing.assert_allclose(poses[:, ROOT, :2], 0.0, atol=1e-9)
    assert np.all(poses[:, J["nose"], 2] > poses[:, ROOT, 2] - 300)  # heads stay above the hips, or nearly


def test_elbows_and_knees_bend_within_their_limits():
    poses = sample_poses(np.random.default_rng(2), 2000)
    for side in "lr":
        elbow = _angle(poses[:, J[f"{side}_shoulder"]], poses[:, J[f"{side}_elbow"]], poses[:, J[f"{side}_wrist"]])
        knee = _angle(poses[:, J[f"{side}_hip"]], poses[:, J[f"{side}_knee"]], poses[:, J[f"{side}_ankle"]])
        assert elbow.max() <= 150 + 1e-6
        assert knee.max() <= 150 + 1e-6


def test_headings_cover_all_directions():
    poses = sample_poses(np.random.default_rng(3), 400, activities="standing")
    across = poses[:, J["l_hip"]] - poses[:, J["r_hip"]]
    heading = np.arctan2(across[:, 1], across[:, 0])
    assert np.histogram(heading, bins=8, range=(-np.pi, np.pi))[0].min() > 20


def test_sample_poses_is_deterministic_with_a_seed():
    a = sample_poses(np.random.default_rng(7), 50)
    b = sample_poses(np.random.default_rng(7), 50)
    np.testing.assert_array_equal(a, b)


def test_moving_people_keep_their_bodies_and_change_posture_smoothly():
    motions = sample_motions(np.random.default_rng(4), 3, 120, activities=["reaching", "sitting", "walking"])
    assert motions.shape == (120, 3, len(JOINTS), 3)
    lengths = bone_lengths(motions.reshape(-1, len(JOINTS), 3)).reshape(120, 3, -1)
    np.testing.assert_allclose(lengths, np.broadcast_to(lengths[:1], lengths.shape), atol=1e-6)  # one body each
    relative = motions - motions[:, :, ROOT : ROOT + 1]
    step = np.linalg.norm(np.diff(relative, axis=0), axis=-1)  # mm per frame, against the root
    assert step.max() < 120.0  # eased: no joint faster than a quick limb (3 m/s at 25 fps)
    travel = np.linalg.norm(relative[-1] - relative[0], axis=-1).max(axis=-1)  # (3,)
    assert (travel > 100.0).all()  # ... yet every person's posture changed over the sequence
    np.testing.assert_array_equal(
        motions, sample_motions(np.random.default_rng(4), 3, 120, activities=["reaching", "sitting", "walking"])
    )


def test_unknown_activity_is_refused_with_the_choices():
    with pytest.raises(ValueError, match="walking"):
        sample_poses(np.random.default_rng(0), 3, activities=["moonwalking"])


def test_random_rigs_look_into_the_space_from_its_edge():
    rng = np.random.default_rng(4)
    for _ in range(10):
        rig = random_rig(rng, space_size=(8000, 6000, 3000))
        assert 3 <= len(rig) <= 8
        for cam in rig:
            assert cam.image_size in IMAGE_SIZES
            assert 1500 <= cam.center[2] <= 5000
            assert np.max(np.abs(cam.center[:2]) / np.array([4000, 3000])) >= 0.9  # at or beyond a wall
            to_middle = np.array([0.0, 0.0, 1000.0]) - cam.center
            assert cam.optical_axis @ to_middle / np.linalg.norm(to_middle) > 0.8


def test_rig_arrays_project_like_camera_project():
    rng = np.random.default_rng(5)
    rig = random_rig(rng, num_cameras=6)
    points = rng.uniform([-5000, -5000, 0], [5000, 5000, 2000], (200, 3))
    pixels, depth, in_view = RigArrays.of(rig).project(points)
    for v, cam in enumerate(rig):
        expected, expected_depth = project(cam, torch.from_numpy(points))
        seen = in_view[v]
        assert seen.any()
        np.testing.assert_allclose(pixels[v][seen], expected.numpy()[seen], atol=1e-6)
        np.testing.assert_allclose(depth[v], expected_depth.numpy(), atol=1e-6)


def test_panoptic_cameras_turned_z_up_project_z_up_points_alike():
    # A camera in Panoptic's y-down world (mm) and a point 1.7 m above its floor (y = -1700).
    cam = look_at(
        "p",
        np.array([3000.0, -2500.0, 2000.0]),
        np.zeros(3),
        focal=1500,
        image_size=(1920, 1080),
        up=np.array([0.0, -1.0, 0.0]),
    )
    point_pan = np.array([[100.0, -1700.0, 300.0]])
    point_zup = np.array([[100.0, 300.0, 1700.0]])  # X_zup = M^T X_pan
    zup = panoptic_to_z_up(cam)
    np.testing.assert_allclose(
        project(zup, torch.from_numpy(point_zup))[0], project(cam, torch.from_numpy(point_pan))[0]
    )
    assert zup.center[2] == pytest.approx(2500.0)


@pytest.mark.skipif(not (SHARED / "data" / "calibrations").is_dir(), reason="needs ../shared/data")
def test_real_rigs_load_with_cameras_above_the_floor():
    rigs = real_rigs(SHARED)
    assert {name: len(c) for name, c in rigs.items()} == {"shelf": 5, "campus": 3, "panoptic": 5}
    for cams in rigs.values():
        assert all(c.center[2] > 900 for c in cams)
        assert all(c.optical_axis[2] < 0.3 for c in cams)  # nobody films the ceiling


def test_clean_scene_heatmap_peaks_match_projections_with_per_camera_widths():
    rig = _two_camera_rig()
    scene = make_scene(
        np.random.default_rng(8),
        rig,
        floor_space((6000, 6000, 2500)),
        num_people=3,
        corruption=Corruption.clean(),
    )
    w, h = heatmap_size_for(rig[0].image_size)
    assert scene.heatmaps.shape == (2, 15, h, w)
    assert scene.heatmaps.max() <= 1.0
    checked = 0
    for v, cam in enumerate(rig):
        own_w, own_h = heatmap_size_for(cam.image_size)
        sigma = 2.0 * np.array([w / own_w, h / own_h])
        uv = to_heatmap_pixels(scene.pixels[v], cam.image_size, (w, h))  # (P, J, 2)
        for p in range(len(scene.poses)):
            for j in range(15):
                if not scene.visible[v, p, j]:
                    continue
                others = np.delete(uv[:, j], p, axis=0)
                if len(others) and np.min(np.linalg.norm((others - uv[p, j]) / sigma, axis=1)) < 6:
                    continue  # another person's blob in the same channel moves the peak
                x, y = np.round(uv[p, j]).astype(int)
                if not (1 <= x < w - 1 and 1 <= y < h - 1):
                    continue
                patch = scene.heatmaps[v, j, y - 1 : y + 2, x - 1 : x + 2].double().numpy()
                lx, ly = np.log(patch[1]), np.log(patch[:, 1])
                peak = np.array(
                    [
                        x + 0.5 * (lx[0] - lx[2]) / (lx[0] - 2 * lx[1] + lx[2]),
                        y + 0.5 * (ly[0] - ly[2]) / (ly[0] - 2 * ly[1] + ly[2]),
                    ]
                )
                np.testing.assert_allclose(peak, uv[p, j], atol=0.02)
                # The log of a Gaussian has second difference -1 / sigma^2: widths follow each camera's size.
                width = np.sqrt(-1 / np.array([lx[0] - 2 * lx[1] + lx[2], ly[0] - 2 * ly[1] + ly[2]]))
                np.testing.assert_allclose(width, sigma, rtol=1e-3)
                checked += 1
    assert checked >= 30


def test_people_stand_inside_the_space_apart_and_on_the_floor():
    rng = np.random.default_rng(9)
    rig = random_rig(rng, num_cameras=5)
    space = floor_space((10000, 10000, 4000))
    placement = Placement()
    for _ in range(5):
        scene = make_scene(rng, rig, space, num_people=6, corruption=Corruption.default(), placement=placement)
        poses = scene.poses
        assert len(poses) >= 4
        assert np.all(np.abs(poses[:, ROOT, :2]) <= 5000 - placement.wall_margin + 1e-6)
        assert np.all(poses[:, [J["l_ankle"], J["r_ankle"]], 2].min(axis=1) <= 100)
        for a in range(len(poses)):
            for b in range(a):
                gap = np.linalg.norm(poses[a][:, None] - poses[b][None], axis=-1).min()
                assert gap >= placement.min_gap
        seen = RigArrays.of(rig).project(poses[:, ROOT])[2]  # (V, P)
        assert np.all(seen.sum(axis=0) >= placement.min_views)


def test_make_scene_is_deterministic_with_a_seed():
    rig = _two_camera_rig()
    space = floor_space((6000, 6000, 2500))
    a = make_scene(np.random.default_rng(10), rig, space, num_people=4, corruption=Corruption.default())
    b = make_scene(np.random.default_rng(10), rig, space, num_people=4, corruption=Corruption.default())
    np.testing.assert_array_equal(a.poses, b.poses)
    assert torch.equal(a.heatmaps, b.heatmaps)


def test_a_joint_behind_a_nearer_body_is_hidden():
    # View 0: person 0 spans x 100..300, y 100..500 at 3 m; person 1 stands behind it at 6 m.
    pixels = np.zeros((1, 2, 15, 2))
    pixels[0, 0, :, 0] = np.linspace(100, 300, 15)
    pixels[0, 0, :, 1] = np.linspace(100, 500, 15)
    pixels[0, 1, :, 0] = np.linspace(180, 600, 15)
    pixels[0, 1, :, 1] = 300.0
    depth = np.stack([np.full(15, 3000.0), np.full(15, 6000.0)])[None]
    hidden = hidden_joints(pixels, depth, np.ones((1, 2, 15), dtype=bool), occluder_width=0.7)
    assert not hidden[0, 0].any()
    behind = (pixels[0, 1, :, 0] >= 130) & (pixels[0, 1, :, 0] <= 270)
    np.testing.assert_array_equal(hidden[0, 1], behind)


def _corrupt_simple(corruption: Corruption, P: int = 3):
    rng = np.random.default_rng(11)
    pixels = rng.uniform(50, 700, (2, P, 15, 2))
    depth = rng.uniform(2000, 8000, (2, P, 15))
    in_view = np.ones((2, P, 15), dtype=bool)
    sizes = np.array([[1032.0, 776.0], [1032.0, 776.0]])
    return pixels, corrupt(
        rng, corruption, pixels, depth, in_view, image_sizes=sizes, heatmap_scale=np.full((2, 2), 4.0)
    )


def test_clean_corruption_reports_every_joint_where_it_is():
    pixels, det = _corrupt_simple(Corruption.clean())
    np.testing.assert_array_equal(det.keypoints[..., :2], pixels)
    assert np.all(det.keypoints[..., 2] == 1.0)
    assert len(det.false_blobs) == 0
    np.testing.assert_array_equal(det.sigma, 2.0)


def test_whole_person_left_right_swap_relabels_the_joints():
    pixels, det = _corrupt_simple(replace(Corruption.clean(), swap_person=1.0))
    np.testing.assert_array_equal(det.keypoints[:, :, J["l_wrist"], :2], pixels[:, :, J["r_wrist"]])
    np.testing.assert_array_equal(det.keypoints[:, :, J["neck"], :2], pixels[:, :, J["neck"]])


def test_a_split_person_is_reported_as_an_upper_body_row_and_a_legs_row():
    pixels, det = _corrupt_simple(replace(Corruption.clean(), split_person=1.0))
    assert det.split.shape == (2, 3) and det.split.all()
    views, owners = frame_detections(np.random.default_rng(0), det.keypoints, det.false_blobs, 2, det.split)
    legs = [J[n] for n in ("mid_hip", "l_hip", "r_hip", "l_knee", "r_knee", "l_ankle", "r_ankle")]
    for v in range(2):
        assert len(views[v].people) == 6 and sorted(owners[v].tolist()) == [0, 0, 1, 1, 2, 2]
        scored = views[v].people[:, :, 2] > 0  # each row is one piece: the legs or the rest, never both
        assert all(row[legs].all() != row[np.setdiff1d(np.arange(15), legs)].any() for row in scored)
        for row, p in zip(views[v].people, owners[v], strict=True):
            np.testing.assert_array_equal(row[row[:, 2] > 0, :2], pixels[v, p][row[:, 2] > 0])
    # Off by default: the draws and rows as before.
    _, plain = _corrupt_simple(Corruption.clean())
    assert not plain.split.any()


def test_default_corruption_drops_weakens_moves_and_adds_blobs():
    c = replace(Corruption.default(), joint_dropout=0.3, false_random=1.0, false_on_person=1.0)
    pixels, det = _corrupt_simple(c, P=4)
    score = det.keypoints[..., 2]
    assert 0.15 < np.mean(score == 0) < 0.6
    assert score.max() <= 1.0 and score[score > 0].min() < 0.6
    assert np.median(np.linalg.norm(det.keypoints[..., :2] - pixels, axis=-1)) > 0.5
    assert len(det.false_blobs) > 20
    assert np.all((det.sigma >= 1.5) & (det.sigma <= 3.0))


def test_missing_views_and_occlusion_lower_what_a_view_sees():
    rig = _two_camera_rig()
    space = floor_space((6000, 6000, 2500))
    heavy = replace(Corruption.default(), view_dropout=1.0, false_random=0.0, false_on_person=0.0)
    scene = make_scene(np.random.default_rng(12), rig, space, num_people=3, corruption=heavy)
    assert scene.heatmaps.max() == 0


def test_a_scene_without_people_has_empty_heatmaps():
    rig = _two_camera_rig()
    scene = make_scene(
        np.random.default_rng(13),
        rig,
        floor_space((6000, 6000, 2500)),
        num_people=0,
        corruption=Corruption.clean(),
    )
    assert scene.poses.shape == (0, 15, 3)
    assert scene.heatmaps.shape[:2] == (2, 15) and scene.heatmaps.max() == 0


def test_limbs_behind_the_own_torso_and_the_nose_of_someone_facing_away_are_hidden():
    pixels = np.zeros((1, 1, 15, 2))
    depth = np.full((1, 1, 15), 3000.0)
    torso = [J[n] for n in ("neck", "mid_hip", "l_shoulder", "r_shoulder", "l_hip", "r_hip")]
    pixels[0, 0, torso] = [[150, 100], [150, 300], [100, 110], [200, 110], [120, 300], [180, 300]]
    pixels[0, 0, J["l_wrist"]] = [150, 200]
    depth[0, 0, J["l_wrist"]] = 3300.0  # behind the torso
    pixels[0, 0, J["r_wrist"]] = [150, 200]
    depth[0, 0, J["r_wrist"]] = 2800.0  # in front of it
    pixels[0, 0, J["l_knee"]] = [400, 200]
    depth[0, 0, J["l_knee"]] = 3300.0  # behind, but beside the torso in the image
    depth[0, 0, J["nose"]] = 3100.0  # facing away
    hidden = self_hidden_joints(pixels, depth, np.ones((1, 1, 15), dtype=bool))
    assert set(np.flatnonzero(hidden[0, 0])) == {J["l_wrist"], J["nose"]}

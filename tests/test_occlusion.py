"""Occlusion reasoning: boxes at the mean joint depth, minimum-depth map, reliability weights, masks."""

from __future__ import annotations

import numpy as np
import pytest

from voxeltrack.camera import Camera, look_at
from voxeltrack.occlusion import occlusion, occlusion_masks
from voxeltrack.poses import Poses3D
from voxeltrack.training.sequences import template_pose

SIZE = (1032, 776)


def _camera() -> Camera:
    # At the origin, 1.2 m high, looking along +x at people standing on the x axis.
    return look_at("c", np.array([0.0, 0.0, 1200.0]), np.array([5000.0, 0.0, 1200.0]), focal=800, image_size=SIZE)


def _poses(*centres: tuple[float, float]) -> Poses3D:
    joints = np.stack([template_pose() + np.array([x, y, 0.0]) for x, y in centres])
    return Poses3D(joints=joints, scores=np.ones(len(centres)))


def test_lone_person_has_full_weight_and_depth_at_mean_joint_depth():
    occ = occlusion(_poses((4000.0, 0.0)), [_camera()])
    assert occ.weights[0, 0] == 1.0
    assert occ.depth[0, 0] == pytest.approx(4000.0 + template_pose()[:, 0].mean())
    u0, v0, u1, v1 = occ.boxes[0, 0]
    assert u0 < (SIZE[0] - 1) / 2 < u1 and v0 < v1


def test_person_right_behind_another_gets_zero_weight():
    occ = occlusion(_poses((3000.0, 0.0), (6000.0, 0.0)), [_camera()])
    assert occ.weights[0, 0] == 1.0
    # The farther person's box is smaller and lies inside the nearer one's: fully hidden.
    assert occ.visible_fraction[1, 0] < 0.05
    assert occ.weights[1, 0] == 0.0


def test_half_hidden_person_keeps_about_half_its_weight():
    # The image's u axis is the world's -y here. Put the nearer (taller) box's left edge on the centre of the
    # farther box: it hides the farther box's right half.
    near = occlusion(_poses((3000.0, 0.0)), [_camera()]).boxes[0, 0]
    half_width_mm = (near[2] - near[0]) / 2 * 3000.0 / 800.0
    occ = occlusion(_poses((3000.0, -half_width_mm), (5000.0, 0.0)), [_camera()])
    assert 0.4 < occ.visible_fraction[1, 0] < 0.6
    assert occ.weights[1, 0] == occ.visible_fraction[1, 0]
    assert occ.weights[0, 0] == 1.0


def test_more_than_seventy_percent_hidden_gives_zero_weight():
    # Scan the nearer person across the farther one: wherever < 30% stays visible, the weight is 0.
    seen = []
    for y in np.linspace(-600.0, 600.0, 25):
        occ = occlusion(_poses((3000.0, y), (5000.0, 0.0)), [_camera()])
        fraction, weight = occ.visible_fraction[1, 0], occ.weights[1, 0]
        assert weight == (fraction if fraction >= 0.3 else 0.0)
        seen.append(fraction)
    assert min(seen) < 0.3 < max(seen)


def test_person_behind_the_camera_or_off_image_is_not_in_view():
    occ = occlusion(_poses((-3000.0, 0.0), (4000.0, 30000.0), (4000.0, 0.0)), [_camera()])
    assert occ.weights[:2, 0].tolist() == [0.0, 0.0]
    assert not occ.in_view[0, 0] and not occ.in_view[1, 0] and occ.in_view[2, 0]
    assert np.isnan(occ.boxes[0, 0]).all() and np.isnan(occ.depth[1, 0])
    assert occ.weights[2, 0] == 1.0


def test_masks_agree_with_visible_fractions():
    rng = np.random.default_rng(3)
    centres = [(rng.uniform(2500, 7000), rng.uniform(-1500, 1500)) for _ in range(8)]
    cams = [_camera(), look_at("b", [0.0, 3000.0, 2500.0], [5000.0, 0.0, 900.0], focal=600, image_size=SIZE)]
    occ = occlusion(_poses(*centres), cams)
    for v in range(2):
        masks = occlusion_masks(occ, v)
        assert masks.shape == (8, 97, 129)
        from voxeltrack.occlusion import _cell_ranges

        r = _cell_ranges(occ.boxes[:, v], np.array([129, 97]), occ.scale)
        cells = (r[:, 2] - r[:, 0]) * (r[:, 3] - r[:, 1])
        np.testing.assert_allclose(masks.sum(axis=(1, 2)) / np.maximum(cells, 1), occ.visible_fraction[:, v])


def test_masks_at_another_image_size_cover_the_same_area():
    occ = occlusion(_poses((3000.0, 300.0), (5000.0, 0.0)), [_camera()])
    small = occlusion_masks(occ, 0)
    full = occlusion_masks(occ, 0, image_size=SIZE, scale=1 / 2)
    assert full.shape == (2, 388, 516)
    np.testing.assert_allclose(full.mean(axis=(1, 2)), small.mean(axis=(1, 2)), atol=0.01)


def test_no_poses_gives_empty_occlusion():
    occ = occlusion(Poses3D.empty(), [_camera()])
    assert occ.weights.shape == (0, 1) and occ.boxes.shape == (0, 1, 4)
    assert occlusion_masks(occ, 0).shape == (0, 97, 129)


def test_select_keeps_the_chosen_poses_rows():
    occ = occlusion(_poses((3000.0, 0.0), (6000.0, 0.0)), [_camera()])
    kept = occ.select(np.array([False, True]))
    assert kept.weights.shape == (1, 1) and kept.boxes.shape == (1, 1, 4)
    assert np.array_equal(kept.weights, occ.weights[1:]) and np.array_equal(kept.depth, occ.depth[1:])
    assert np.array_equal(kept.visible_fraction, occ.visible_fraction[1:], equal_nan=True)

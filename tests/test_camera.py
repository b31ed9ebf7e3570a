from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from voxeltrack.camera import Camera, look_at, normalized_pixels, project, to_heatmap_pixels, visible

FIXTURES = Path(__file__).parent / "fixtures"
SHARED = Path(__file__).resolve().parents[1] / ".." / "shared"


def _camera(dist=(0.0, 0.0, 0.0, 0.0, 0.0)) -> Camera:
    cam = look_at(
        "c",
        np.array([4000.0, -3000.0, 2500.0]),
        np.array([0.0, 0.0, 900.0]),
        focal=1000.0,
        image_size=(1032, 776),
    )
    K = cam.K.copy()
    K[0, 1] = 0.0
    return Camera(name="c", K=K, R=cam.R, t=cam.t, image_size=cam.image_size, dist=np.array(dist))


def test_project_matches_opencv_with_distortion():
    cam = _camera(dist=(-0.21, 0.08, 0.0012, -0.0007, -0.01))
    rng = np.random.default_rng(0)
    points = rng.uniform([-2000, -2000, 0], [2000, 2000, 2000], (200, 3))
    ours, depth = project(cam, torch.from_numpy(points))
    rvec, _ = cv2.Rodrigues(cam.R)
    theirs, _ = cv2.projectPoints(points, rvec, cam.t, cam.K, cam.dist)
    assert np.allclose(ours.numpy(), theirs[:, 0], atol=1e-6)
    assert np.all(depth.numpy() > 0)


def test_camera_centre_and_axis():
    cam = _camera()
    assert np.allclose(cam.center, [4000.0, -3000.0, 2500.0])
    axis = np.array([0.0, 0.0, 900.0]) - cam.center
    assert np.allclose(cam.optical_axis, axis / np.linalg.norm(axis))


def test_points_behind_the_camera_are_not_visible():
    cam = _camera()
    behind = torch.from_numpy(cam.center + 1000 * -cam.optical_axis)[None]
    front = torch.tensor([[0.0, 0.0, 900.0]], dtype=torch.float64)
    assert not bool(visible(cam, behind)[0])
    assert bool(visible(cam, front)[0])


@settings(max_examples=30, deadline=None)
@given(st.integers(100, 3000), st.integers(100, 3000), st.floats(0.3, 3.0))
def test_scaled_camera_projects_to_scaled_pixels(w, h, s):
    cam = Camera(
        name="c",
        K=np.array([[800.0, 0, w / 2], [0, 820.0, h / 2], [0, 0, 1]]),
        R=np.eye(3),
        t=np.array([0.0, 0.0, 3000.0]),
        image_size=(w, h),
    )
    new = (max(1, round(w * s)), max(1, round(h * s)))
    small = cam.scaled(new)
    pts = torch.tensor([[100.0, -50.0, 200.0], [-300.0, 120.0, 0.0]], dtype=torch.float64)
    a, _ = project(cam, pts)
    b, _ = project(small, pts)
    expected = to_heatmap_pixels(a, cam.image_size, new)  # the same pixel-centre mapping as heatmaps use
    assert torch.allclose(b, expected, atol=1e-6)
    # and grid_sample coordinates do not depend on the resolution at all
    assert torch.allclose(normalized_pixels(cam, a), normalized_pixels(small, b), atol=1e-9)


def test_project_rig_equals_per_camera_projection():
    from voxeltrack.camera import project_rig

    cams = [_camera(dist=(-0.2, 0.05, 0.001, 0.0, 0.0)), _camera()]
    rng = np.random.default_rng(1)
    pts = torch.from_numpy(rng.uniform([-6000, -6000, -500], [6000, 6000, 3000], (500, 3)))
    pixels, depth, seen = project_rig(cams, pts)
    for v, cam in enumerate(cams):
        p, d = project(cam, pts)
        s = visible(cam, pts)
        assert torch.equal(seen[v], s)
        assert torch.allclose(pixels[v][s], p[s], atol=1e-6)
        assert torch.allclose(depth[v], d)


def test_grid_coordinates_equal_normalised_projection_for_plain_and_distorted_views():
    from voxeltrack.camera import UNSEEN, grid_coordinates

    # Mixed rig: the undistorted views take the folded-matrix path, the distorted one project_rig's.
    cams = [_camera(), _camera(dist=(-0.2, 0.05, 0.001, 0.0, 0.0)), _camera()]
    rng = np.random.default_rng(2)
    pts = torch.from_numpy(rng.uniform([-6000, -6000, -500], [6000, 6000, 3000], (2000, 3)))
    grid, seen = grid_coordinates(cams, pts)
    for v, cam in enumerate(cams):
        p, _ = project(cam, pts)
        s = visible(cam, pts)
        assert torch.equal(seen[v], s)
        assert 0 < int(s.sum()) < len(pts)  # both cases occur
        assert torch.allclose(grid[v][s], normalized_pixels(cam, p[s]).float(), atol=1e-5)
        assert bool((grid[v][~s] == UNSEEN).all())  # unseen points sample as zero padding


def test_triangulate_recovers_points_from_distorted_views_and_needs_two():
    from voxeltrack.camera import project_rig, triangulate

    cams = [
        Camera(
            name=f"c{i}",
            K=base.K,
            R=base.R,
            t=base.t,
            image_size=base.image_size,
            dist=np.array([-0.2, 0.07, 0.001, -0.0005, -0.01]) * (i % 2),
        )
        for i, base in enumerate(
            look_at(f"c{i}", np.array(centre), np.array([0.0, 0.0, 900.0]), focal=1000.0, image_size=(1032, 776))
            for i, centre in enumerate([(4000, -3000, 2500), (-4000, -2500, 2000), (0, 4500, 2800)])
        )
    ]
    rng = np.random.default_rng(1)
    points = rng.uniform([-1500, -1500, 0], [1500, 1500, 1800], (50, 3))
    pixels, _, seen = project_rig(cams, torch.from_numpy(points))
    assert bool(seen.all())
    used = np.ones((3, 50), bool)
    used[1:, 0] = False  # point 0: one view only
    used[2, 1] = False  # point 1: two views
    out = triangulate(cams, pixels.numpy(), used)
    assert np.isnan(out[0]).all()
    assert np.abs(out[1:] - points[1:]).max() < 1e-3


def _real_distorted_rigs() -> dict[str, list[Camera]]:
    from voxeltrack.io.calibration import load_calibration

    rigs = {"pose2sim": list(load_calibration(FIXTURES / "pose2sim_multiperson_calib.qca.txt").cameras)}
    panoptic = SHARED / "data" / "panoptic_demo" / "camera_parameters.json"
    if panoptic.is_file():  # strong barrel distortion (k1 about -0.3)
        rigs["panoptic"] = list(load_calibration(panoptic).cameras)
    return rigs


@pytest.mark.parametrize("name", ["pose2sim", "panoptic"])
def test_numpy_and_torch_projections_agree_with_opencv_on_real_calibrations(name):
    from voxeltrack.camera import project_rig, project_views

    rigs = _real_distorted_rigs()
    if name not in rigs:
        pytest.skip("shared data not present")
    cams = [*rigs[name], _camera()]  # and a view without distortion: a mixed rig
    assert all(c.dist.any() for c in cams[:-1])
    centre = np.mean([c.center for c in cams], axis=0)
    rng = np.random.default_rng(3)
    points = centre + rng.uniform(-4000, 4000, (3000, 3))
    pixels_np, depth_np, in_fov = project_views(cams, points)
    pixels_rig, depth_rig, seen = project_rig(cams, torch.from_numpy(points))
    for v, cam in enumerate(cams):
        pixels, depth = project(cam, torch.from_numpy(points))
        ok = seen[v].numpy()
        assert ok.sum() > 50
        np.testing.assert_allclose(pixels_np[v][ok], pixels.numpy()[ok], rtol=0, atol=1e-9)
        np.testing.assert_allclose(pixels_rig[v].numpy()[ok], pixels.numpy()[ok], rtol=0, atol=1e-9)
        np.testing.assert_allclose(depth_np[v], depth.numpy(), rtol=0, atol=1e-9)
        np.testing.assert_allclose(depth_rig[v].numpy(), depth.numpy(), rtol=0, atol=1e-9)
        assert np.array_equal(ok, in_fov[v] & (depth_np[v] > 1.0) & _inside(pixels_np[v], cam.image_size))
        opencv, _ = cv2.projectPoints(points[ok], cam.R, cam.t, cam.K, cam.dist)  # R itself: no Rodrigues round trip
        np.testing.assert_allclose(pixels_np[v][ok], opencv[:, 0], rtol=0, atol=1e-6)


def _inside(pixels: np.ndarray, image_size: tuple[int, int]) -> np.ndarray:
    return np.all((pixels >= -0.5) & (pixels <= np.array(image_size) - 0.5), axis=-1)


def test_distort_is_the_same_polynomial_for_numpy_and_torch():
    from voxeltrack.camera import distort

    dist = [-0.29, 0.18, -2.5e-4, 2.2e-4, -0.046]
    xy = np.random.default_rng(4).uniform(-3.0, 3.0, (2, 1000))  # past the trusted radius too
    xd_np, yd_np = distort(xy[0], xy[1], dist)
    xd_t, yd_t = distort(torch.from_numpy(xy[0]), torch.from_numpy(xy[1]), dist)
    assert np.array_equal(xd_np, xd_t.numpy()) and np.array_equal(yd_np, yd_t.numpy())
    inner = np.all(np.abs(xy) < 2.5, axis=0)
    opencv = cv2.projectPoints(
        np.stack([xy[0], xy[1], np.ones(1000)], axis=1)[inner], np.zeros(3), np.zeros(3), np.eye(3), np.array(dist)
    )[0][:, 0]
    np.testing.assert_allclose(np.stack([xd_np, yd_np], axis=1)[inner], opencv, rtol=0, atol=1e-9)

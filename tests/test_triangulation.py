"""Multi-view triangulation: DLT and two-view solutions, the inlier gate, epipolar distances, candidates' 3D joints."""

from dataclasses import replace

import numpy as np

from voxeltrack.camera import project_views
from voxeltrack.io.detections import FrameDetections
from voxeltrack.skeleton import NUM_JOINTS, J
from voxeltrack.triangulation import (
    Inliers,
    ViewArrays,
    candidate_joints,
    dlt,
    epipolar_distance,
    normalised,
    reprojection_error,
    two_view,
)

from .refine_scenes import ring_cameras

_INLIERS = Inliers(mm=60.0, px=8.0)


def _ring(num: int = 4):
    """test_refine's ring of cameras (5 m out, 2.5 m up, looking at (0, 0, 1 m)) with some lens distortion."""
    return [replace(cam, dist=np.array([-0.1, 0.02, 0.0, 0.0, 0.0])) for cam in ring_cameras(num)]


def _observed(cameras, points):
    """Normalised coordinates (V, N, 2) of world points (N, 3) as the views' pixels give them."""
    pixels = project_views(cameras, points)[0]  # (V, N, 2)
    return np.stack([normalised(cam, px) for cam, px in zip(cameras, pixels, strict=True)])


def test_dlt_and_two_view_recover_exact_points_and_need_two_weighted_views():
    cameras = _ring()
    rig = ViewArrays.of(cameras)
    points = np.array([[0.0, 0.0, 1000.0], [400.0, -300.0, 200.0], [-800.0, 500.0, 1700.0]])
    xy = _observed(cameras, points)
    w = np.ones((len(cameras), 2, len(points)))
    w[1:, 1, 0] = 0.0  # the second hypothesis of the first point: one view only
    X = dlt(rig.P, xy, w)
    np.testing.assert_allclose(X[0], points, atol=1e-3)
    np.testing.assert_allclose(X[1, 1:], points[1:], atol=1e-3)
    assert np.isnan(X[1, 0]).all()
    np.testing.assert_allclose(two_view(rig.P[0], xy[0], rig.P[2], xy[2]), points, atol=1e-3)


def test_reprojection_error_is_in_gate_units_and_refuses_points_behind_a_camera():
    cameras = _ring()
    rig = ViewArrays.of(cameras)
    point = np.array([[0.0, 0.0, 1000.0]])
    xy = _observed(cameras, point)
    at = reprojection_error(rig, point[None], xy, _INLIERS)  # (V, 1, 1)
    assert np.all(at < 1e-6)
    # 30 mm up, nearly across every view's line of sight (1.5 m below the cameras, 5 m away): at 5 m the 60 mm
    # gate is wider than 8 px, so about half of it.
    off = reprojection_error(rig, (point + np.array([0.0, 0.0, 30.0]))[None], xy, _INLIERS)
    np.testing.assert_allclose(off, 0.48, atol=0.01)
    behind = 2 * cameras[0].center - point  # mirrored through camera 0's centre
    assert np.isinf(reprojection_error(rig, behind[None], xy, _INLIERS)[0]).all()


def test_epipolar_distance_is_zero_for_one_point_and_not_for_another():
    cameras = _ring()
    rig = ViewArrays.of(cameras)
    xy = _observed(cameras, np.array([[0.0, 0.0, 1000.0], [600.0, 600.0, 300.0]]))
    same = epipolar_distance(rig, 0, 1, xy[0], xy[1])
    crossed = epipolar_distance(rig, 0, 1, xy[0], xy[1, ::-1])
    assert np.all(same < 1e-9)
    assert np.all(crossed > 0.01)


def test_candidate_joints_give_each_person_one_joint_from_every_view():
    cameras = _ring()
    rig = ViewArrays.of(cameras)
    necks = np.array([[-300.0, 0.0, 1500.0], [300.0, 0.0, 1500.0]])  # two people 0.6 m apart
    pixels = project_views(cameras, necks)[0]  # (V, 2, 2)
    views = []
    for v in range(len(cameras)):
        cands = [np.zeros((0, 3)) for _ in range(NUM_JOINTS)]
        cands[J["neck"]] = np.concatenate([pixels[v], np.full((2, 1), 0.9)], axis=1)
        views.append(FrameDetections(candidates=cands))
    found, _ = candidate_joints(rig, views, _INLIERS, min_score=0.05, nms_mm=120.0)
    assert set(found) == {J["neck"]}
    points, members = found[J["neck"]]
    assert points.shape == (2, 3) and members.shape == (len(cameras), 2)
    order = np.argsort(points[:, 0])
    np.testing.assert_allclose(points[order], necks, atol=1e-3)
    assert np.all(members >= 0)
    for v in range(len(cameras)):  # each candidate serves one 3D joint
        assert sorted(members[v]) == [0, 1]


def _crowd(rng, num_people: int, noise_px: float, wrist_seen: float):
    """Views of ``num_people`` necks (every view, nearly) and left wrists (each view with chance ``wrist_seen``)
    in a 1.2 m square, their candidates off by ``noise_px`` (one standard deviation per axis)."""
    cameras = _ring(5)
    xy = rng.uniform(-600.0, 600.0, (num_people, 2))
    wrists = np.concatenate([xy, rng.uniform(800.0, 1400.0, (num_people, 1))], axis=1)
    necks = wrists + np.array([0.0, 0.0, 500.0])
    views = []
    for v in range(len(cameras)):
        cands = [np.zeros((0, 3)) for _ in range(NUM_JOINTS)]
        for j, points, seen_share in ((J["neck"], necks, 0.95), (J["l_wrist"], wrists, wrist_seen)):
            px = project_views(cameras, points)[0][v] + rng.normal(0.0, noise_px, (num_people, 2))
            seen = rng.random(num_people) < seen_share
            cands[j] = np.concatenate([px[seen], np.full((int(seen.sum()), 1), 0.9)], axis=1)
        views.append(FrameDetections(candidates=cands))
    return cameras, views, necks, wrists


def test_the_noise_as_a_frame_shows_it_is_its_detectors():
    from voxeltrack.triangulation import _spread_mm

    rng = np.random.default_rng(1)
    for noise_px in (1.0, 3.0):
        cameras, views, necks, _ = _crowd(rng, 12, noise_px, 0.5)
        rig = ViewArrays.of(cameras)
        found, _ = candidate_joints(rig, views, _INLIERS, min_score=0.05, nms_mm=120.0)
        xy = [
            [normalised(cam, det.candidates[j][:, :2]) for cam, det in zip(cameras, views, strict=True)]
            for j in range(NUM_JOINTS)
        ]
        sigma = _spread_mm(rig, xy, {J["neck"]: found[J["neck"]]})
        # The cameras are 5 m out with a focal length of 1400 px.
        depth = np.median(np.linalg.norm(necks[None] - np.stack([c.center for c in cameras])[:, None], axis=-1))
        expected = noise_px * depth / 1400.0
        assert sigma is not None and 0.75 * expected < sigma < 1.35 * expected, (noise_px, sigma, expected)


def test_a_tight_detector_gets_a_tight_gate_and_two_view_joints_back_from_crossings():
    # Six wrists in a 1.2 m square, each in about half the views, 1 px of noise: with the 60 mm gate, crossings of
    # two people's rays take three views' candidates and the wrists seen twice lose theirs.
    rng = np.random.default_rng(0)
    found = {0.0: 0, 3.0: 0}
    for _ in range(20):
        cameras, views, _, wrists = _crowd(rng, 6, 1.0, 0.55)
        rig = ViewArrays.of(cameras)
        for sigmas in found:
            got, gate = candidate_joints(rig, views, _INLIERS, min_score=0.05, nms_mm=120.0, noise_sigmas=sigmas)
            # The gate they were joined with comes back (the tree's ``_own_pair`` meets by it): 1 px is ~4 mm here.
            assert gate.px == _INLIERS.px and (gate.mm < 0.5 * _INLIERS.mm if sigmas else gate.mm == _INLIERS.mm)
            points = got[J["l_wrist"]][0]
            found[sigmas] += int((np.linalg.norm(points[None] - wrists[:, None], axis=-1).min(1) < 30.0).sum())
    assert found[3.0] >= found[0.0] + 6, found


def test_the_masked_median_is_numpys_median_of_the_kept_entries():
    from voxeltrack.triangulation import masked_median

    rng = np.random.default_rng(3)
    x = rng.normal(size=(200, 15))
    mask = rng.random((200, 15)) < 0.6
    mask[0] = False  # a row with nothing kept
    got = masked_median(x, mask)
    assert np.isnan(got[0])
    np.testing.assert_allclose(got[1:], [np.median(row[m]) for row, m in zip(x[1:], mask[1:], strict=True)])

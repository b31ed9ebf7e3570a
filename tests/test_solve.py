"""The consensus solve's own pieces (solve.py); the solve through the whole refinement is tests/test_refine.py's."""

import numpy as np
from scipy.optimize import least_squares

from voxeltrack.camera import look_at, project_views
from voxeltrack.skeleton import J, plausible_bones
from voxeltrack.solve import bone_prior, reprojection_dlt
from voxeltrack.training.synthetic import sample_poses
from voxeltrack.triangulation import ViewArrays, dlt, normalised


def test_joints_are_solved_by_reprojection_error_not_by_dlts_depth_weighted_residual():
    # One camera 4 m from the joints, two 30 m away (a court's near and far sides); the same 3 px error in each.
    target = np.array([0.0, 0.0, 1000.0])
    spots = [(4000.0, 0.0), (-30000.0, 8000.0), (-30000.0, -8000.0)]
    cameras = [
        look_at(f"c{i}", np.array([x, y, 3000.0]), target, focal=1200.0, image_size=(1920, 1080))
        for i, (x, y) in enumerate(spots)
    ]
    rig = ViewArrays.of(cameras)
    points = target + np.random.default_rng(1).normal(0.0, 300.0, (20, 3))
    pixels = project_views(cameras, points)[0]  # (V, N, 2)
    noise = np.random.default_rng(2).normal(0.0, 1.0, pixels.shape)
    pixels = pixels + 3.0 * noise / np.linalg.norm(noise, axis=-1, keepdims=True)
    xy = np.stack([normalised(c, p) for c, p in zip(cameras, pixels, strict=True)])
    w = np.ones(xy.shape[:2])

    def residual(X, n):
        return (project_views(cameras, X[None])[0][:, 0] - pixels[:, n]).ravel()

    plain = dlt(rig.P, xy, w[:, None])[0]
    best = np.array([least_squares(residual, plain[n], args=(n,), x_scale=100.0).x for n in range(len(points))])
    ours = reprojection_dlt(rig.P, xy, w)
    assert np.median(np.linalg.norm(plain - best, axis=-1)) > 30.0  # the set-up tells the two apart
    assert np.median(np.linalg.norm(ours - best, axis=-1)) < 6.0


def test_the_bone_prior_keeps_a_placed_shoulder_whose_arn_joint_sits_on_the_other_shoulder():
    pose = sample_poses(np.random.default_rng(0), 1, activities={"standing": 1.0})[0]
    arm, other = [J["r_shoulder"], J["r_elbow"], J["r_wrist"]], [J["l_shoulder"], J["l_elbow"], J["l_wrist"]]
    arn = pose.copy()
    arn[arm] = pose[other] + 5.0  # ARN had the right arm on the left one
    refined = arn.copy()
    refined[J["r_shoulder"]] = pose[J["r_shoulder"]]  # the views placed the shoulder; its elbow stayed on the left's
    assert not plausible_bones(refined).all()
    out = bone_prior(refined[None], arn[None])[0]
    assert np.allclose(out[J["r_shoulder"]], pose[J["r_shoulder"]])
    # A refined joint that broke its bones on a wild ray is still put back.
    wild = pose.copy()
    wild[J["r_knee"]] += np.array([0.0, 900.0, 0.0])
    assert np.allclose(bone_prior(wild[None], pose[None])[0], pose)

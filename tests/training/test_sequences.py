"""Synthetic tracking sequences: what they contain, and that their feature maps behave like real ones."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from voxeltrack.appearance import fuse, sample_features
from voxeltrack.occlusion import occlusion
from voxeltrack.poses import Poses3D
from voxeltrack.skeleton import ROOT
from voxeltrack.training.sequences import SequenceConfig, make_sequence, render_feature_maps, template_pose

SMALL = SequenceConfig(num_people=4, num_frames=60, image_size=(516, 388), feature_dim=16)


def test_sequence_is_deterministic_in_its_seed():
    a, b = make_sequence(SMALL, seed=3), make_sequence(SMALL, seed=3)
    np.testing.assert_array_equal(a.positions, b.positions)
    np.testing.assert_array_equal(a.detections[10].joints, b.detections[10].joints)
    assert not np.array_equal(make_sequence(SMALL, seed=4).positions, a.positions)


def test_people_walk_smoothly_and_detections_are_noisy_copies():
    seq = make_sequence(SMALL, seed=0)
    roots = seq.positions[:, :, ROOT]  # (T, N, 3)
    step = np.linalg.norm(np.diff(roots, axis=0), axis=-1)  # mm per frame
    assert step.max() < 2500.0 / SMALL.fps  # nobody faster than 2.5 m/s
    errors = []
    for t in range(seq.num_frames):
        people = seq.detection_people[t]
        real = people >= 0
        assert seq.inside[t, people[real]].all()  # only people in the space are detected
        errors.append(np.linalg.norm(seq.detections[t].joints[real] - seq.positions[t, people[real]], axis=-1))
    mean_error = np.concatenate(errors).mean()
    assert 10.0 < mean_error < 25.0  # an estimator's ~15 mm


def test_identities_are_distinct_but_similar():
    seq = make_sequence(SequenceConfig(num_people=8, num_frames=2, feature_dim=64), seed=0)
    cos = seq.identities @ seq.identities.T
    off = cos[~np.eye(8, dtype=bool)]
    np.testing.assert_allclose(np.diag(cos), 1.0, atol=1e-5)
    assert abs(off.mean() - 0.7) < 0.1 and off.max() < 0.95  # the default: people dressed alike


def test_people_meet_cross_and_step_out_and_back():
    config = SequenceConfig(num_people=6, num_frames=400, ghost_rate=0.05, exit_probability=0.4)
    seq = make_sequence(config, seed=0)
    roots = seq.positions[:, :, ROOT, :2]
    gap = np.linalg.norm(roots[:, :, None] - roots[:, None], axis=-1)  # (T, N, N) mm
    pairs = ~np.eye(6, dtype=bool)
    side_by_side = ((gap < 800.0) & pairs).sum(axis=0)  # frames each pair spent close
    assert side_by_side.max() >= SMALL.fps  # some pair stood together for a second or more
    absences = np.diff(seq.inside.astype(int), axis=0)
    assert (absences == -1).sum() >= 1 and (absences == 1).sum() >= 1  # someone left and came back
    for person in range(6):  # ... within the 30 frames a track waits (at 25 fps)
        left, back = np.flatnonzero(absences[:, person] == -1), np.flatnonzero(absences[:, person] == 1)
        for t in left[left < back.max(initial=-1)]:
            assert back[back > t][0] - t <= 30
    real = sum(int((p >= 0).sum()) for p in seq.detection_people)
    ghosts = sum(int((p < 0).sum()) for p in seq.detection_people)
    assert ghosts > 0  # ghost poses appear
    assert 0.9 * seq.inside.sum() < real < seq.inside.sum()  # and some people are missed


def test_gt_holds_exactly_the_people_inside():
    seq = make_sequence(SMALL, seed=1)
    ids, joints = seq.gt(5)
    assert ids.tolist() == (np.flatnonzero(seq.inside[5]) + 1).tolist()
    assert joints.shape == (len(ids), 15, 3)


def test_hidden_people_sample_someone_else_and_get_low_weight():
    # Two people on one camera's line of sight: the farther one's root shows the nearer one's feature there.
    seq = make_sequence(SequenceConfig(num_people=2, num_frames=1, feature_dim=16, ghost_rate=0.0), seed=0)
    cam = seq.cameras[0]
    centre = cam.center[:2]
    direction = -centre / np.linalg.norm(centre)
    positions = seq.positions.copy()
    for k, distance in enumerate((3000.0, 6000.0)):
        positions[0, k] = template_pose() + np.array([*(centre + direction * distance), 0.0])
    placed = replace(seq, positions=positions)
    maps = render_feature_maps(placed, 0)
    roots = positions[0, :, ROOT]
    features = sample_features(maps, placed.cameras, roots)  # (2, V, d)
    near, far = placed.identities
    own = features[1, 0] @ far / np.linalg.norm(features[1, 0])
    other = features[1, 0] @ near / np.linalg.norm(features[1, 0])
    assert other > own  # view 0 shows the nearer person where the farther one's root projects
    occ = occlusion(Poses3D(joints=positions[0], scores=np.ones(2)), placed.cameras)
    assert occ.weights[1, 0] == 0.0 and occ.weights[0, 0] == 1.0
    fused = fuse(features, occ.weights)
    assert fused[1] @ far > fused[1] @ near  # with the hidden view left out, the fused feature is right

"""Failure metrics on hand-made cases: tails, confusions, duplicates, ghosts, misses."""

import numpy as np
import pytest

from voxeltrack.failures import failure_scores, match_poses, pcp_all
from voxeltrack.skeleton import J
from voxeltrack.training.synthetic import sample_poses


def _two_people(gap_mm: float = 500.0) -> np.ndarray:
    pose = sample_poses(np.random.default_rng(0), 1)[0]
    return np.stack([pose, pose + np.array([gap_mm, 0.0, 0.0])])


def test_exact_predictions_have_no_error_no_confusion_and_no_extras():
    gt = _two_people()
    s = failure_scores([gt[::-1].copy()], [gt])
    assert s.median == 0.0 and s.p90 == 0.0 and s.over_100 == 0.0
    assert s.confusion == 0.0 and s.duplicates == 0.0 and s.ghosts == 0.0 and s.misses == 0.0
    np.testing.assert_array_equal(s.per_joint_mean, 0.0)


def test_a_wrist_on_the_neighbours_wrist_counts_as_a_confusion_and_carries_the_wrist_mean():
    gt = _two_people(500.0)
    pred = gt.copy()
    pred[0, J["l_wrist"]] = gt[1, J["l_wrist"]]
    s = failure_scores([pred], [gt])
    assert s.confusion == pytest.approx(1 / 30)
    assert s.per_joint_mean[J["l_wrist"]] == pytest.approx(250.0)  # 500 mm on one of two people
    assert np.all(np.delete(s.per_joint_mean, J["l_wrist"]) == 0.0)
    assert s.over_100 == pytest.approx(1 / 30)


def test_tails_are_taken_over_matched_joints():
    gt = _two_people(3000.0)
    pred = gt.copy()
    pred[0, :3, 2] += 150.0  # three joints of one person 150 mm off
    s = failure_scores([pred], [gt])
    assert s.over_100 == pytest.approx(3 / 30)
    assert s.p90 == pytest.approx(np.percentile(np.r_[np.full(3, 150.0), np.zeros(27)], 90))
    assert s.median == 0.0


def test_a_second_pose_on_someone_is_a_duplicate_and_a_pose_where_nobody_is_a_ghost():
    gt = _two_people(2000.0)
    near = gt[0] + np.array([80.0, 0.0, 0.0])
    far = gt[0] + np.array([0.0, 5000.0, 0.0])
    s = failure_scores([np.stack([gt[0], gt[1], near, far])], [gt])
    assert s.duplicates == pytest.approx(0.5) and s.ghosts == pytest.approx(0.5)
    assert s.misses == 0.0 and s.num_predicted == 4 and s.num_true == 2


def test_a_person_nobody_found_is_a_miss():
    gt = _two_people(2000.0)
    s = failure_scores([gt[:1]], [gt])
    assert s.misses == pytest.approx(0.5) and s.ghosts == 0.0


def test_matching_is_one_to_one_and_gated():
    gt = _two_people(2000.0)
    pairs = match_poses(np.stack([gt[1], gt[0] + 600.0]), gt, match_mm=500.0)
    assert pairs == [(0, 1)]


def test_pcp_is_full_for_exact_poses_and_falls_when_limbs_move():
    gt = _two_people(2000.0)
    assert pcp_all([gt], [gt]) == pytest.approx(1.0)
    bent = gt.copy()
    bent[:, J["l_wrist"]] += 400.0
    assert pcp_all([bent], [gt]) == pytest.approx(0.9)

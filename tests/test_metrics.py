"""Metrics: PCP3D (Shelf/Campus rules), AP_K / recall / MPJPE (Panoptic rules), per-joint CLEAR MOT / IDF1."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from voxeltrack.metrics import (
    SHELF_LIMBS,
    ap_mpjpe,
    load_actors_gt,
    paper15_to_shelf14,
    pcp3d,
    tracking_scores,
)
from voxeltrack.skeleton import J
from voxeltrack.training.sequences import template_pose

SHELF = Path(__file__).parents[1] / ".." / "shared" / "data" / "fixtures" / "shelf_3frames"


def _shelf_gt(num_frames: int = 3) -> np.ndarray:
    """(2, T, 14, 3) mm: two template people, as Shelf ground truth."""
    people = [template_pose(), template_pose() + np.array([2000.0, 500.0, 0.0])]
    return np.stack([np.stack([paper15_to_shelf14(p)] * num_frames) for p in people])


def _reference_pcp(gt: np.ndarray, pred14: list[np.ndarray]) -> np.ndarray:
    """The Shelf protocol spelled out joint by joint, one actor, frame and limb at a time."""
    correct = np.zeros(gt.shape[0])
    total = np.zeros(gt.shape[0])
    for t, pred in enumerate(pred14):
        for a in range(gt.shape[0]):
            g = gt[a, t]
            errors = [np.mean([np.linalg.norm(p[k] - g[k]) for k in range(14)]) for p in pred]
            p = pred[int(np.argmin(errors))]
            limbs = [(p[s], p[e], g[s], g[e]) for s, e in SHELF_LIMBS]
            limbs.append(((p[2] + p[3]) / 2, p[12], (g[2] + g[3]) / 2, g[12]))
            for ps, pe, gs, ge in limbs:
                total[a] += 1
                mean_error = (np.linalg.norm(ps - gs) + np.linalg.norm(pe - ge)) / 2
                correct[a] += mean_error <= 0.5 * np.linalg.norm(gs - ge)
    return correct / total


def test_pcp_of_ground_truth_as_prediction_is_one():
    gt = _shelf_gt()
    result = pcp3d(gt, [gt[:, t] for t in range(3)])
    assert result.per_actor.tolist() == [1.0, 1.0]
    assert result.average == 1.0 and result.recall_500 == 1.0


def test_pcp_drops_exactly_the_limbs_a_perturbed_joint_breaks():
    gt = _shelf_gt(1)
    pred = gt[:, 0].copy()
    pred[0, 11] += [0.0, 0.0, 400.0]  # actor 1's left wrist: breaks the left forearm only
    pred[1, 0] += [500.0, 0.0, 0.0]  # actor 2's right ankle: the right shin (mean error 250 > 430 / 2)
    pred[1, 12] += [0.0, 0.0, 700.0]  # ... and bottom_head: the head and the torso (mid-hip -> bottom_head)
    result = pcp3d(gt, [pred])
    assert result.per_actor.tolist() == [0.9, 0.7]
    assert result.per_bone_group["lower_arms"].tolist() == [0.5, 1.0]
    assert result.per_bone_group["torso"].tolist() == [1.0, 0.0]


def test_pcp_matches_the_protocol_spelled_out():
    rng = np.random.default_rng(0)
    gt = _shelf_gt(4)
    preds15 = [
        np.stack([template_pose(), template_pose() + [2000.0, 500.0, 0.0], template_pose() + [900.0, 0, 0]])
        + rng.normal(0, 60.0, (3, 15, 3))
        for _ in range(4)
    ]
    result = pcp3d(gt, preds15)
    expected = _reference_pcp(gt, [paper15_to_shelf14(p) for p in preds15])
    np.testing.assert_allclose(result.per_actor, expected)
    assert 0.0 < result.average < 1.0


def test_paper15_head_rule_puts_head_above_the_neck():
    pose = template_pose()
    shelf = paper15_to_shelf14(pose)
    neck, nose = pose[J["neck"]], pose[J["nose"]]
    np.testing.assert_allclose(shelf[12], (neck + nose) / 2)
    np.testing.assert_allclose(shelf[13], neck + np.array([0.9375, 0.9375, 1.5]) * (nose - neck))
    limbs = [J["r_ankle"], J["l_ankle"], J["r_wrist"], J["l_wrist"]]
    np.testing.assert_allclose(shelf[[0, 5, 6, 11]], pose[limbs])


def test_absent_actor_is_nan_and_frames_without_predictions_score_zero():
    gt = _shelf_gt(2)
    gt[1] = np.nan
    result = pcp3d(gt, [gt[:, 0], np.zeros((0, 14, 3))])
    assert result.per_actor[0] == 0.5 and np.isnan(result.per_actor[1])
    assert result.average == 0.5


@pytest.mark.skipif(not SHELF.exists(), reason="shared Shelf fixture not present")
def test_shelf_fixture_gt_scores_one_and_a_shifted_actor_drops():
    gt_npy = load_actors_gt(SHELF / "actorsGT.npy")
    gt_mat = load_actors_gt(SHELF / "actorsGT.mat")
    present = ~np.isnan(gt_mat[:, 0, 0, 0])
    np.testing.assert_allclose(gt_mat[present], gt_npy)  # the .npy keeps only the actors present
    T = gt_npy.shape[1]
    assert pcp3d(gt_mat, [gt_npy[:, t] for t in range(T)]).per_actor[present].tolist() == [1.0, 1.0]
    shifted = gt_npy.copy()
    shifted[0] += [0.0, 0.0, 150.0]  # 15 cm up: short limbs (forearms, shins, head) fail, long ones hold
    result = pcp3d(gt_npy, [shifted[:, t] for t in range(T)])
    expected = _reference_pcp(gt_npy, [shifted[:, t] for t in range(T)])
    np.testing.assert_allclose(result.per_actor, expected)
    assert result.per_actor[0] < 1.0 and result.per_actor[1] == 1.0


def _people(*offsets: float) -> np.ndarray:
    return np.stack([template_pose() + [o, 0.0, 0.0] for o in offsets]).reshape(-1, 15, 3)


def test_ap_ranks_by_score_and_counts_duplicates_as_false_positives():
    gt = [_people(0.0, 3000.0)]
    near = _people(0.0, 3000.0) + 20.0 / np.sqrt(3)  # 20 mm MPJPE each
    preds = [np.concatenate([near[:1], near[:1], near[1:]])]  # a duplicate of the first person
    top_duplicate = ap_mpjpe(preds, [np.array([0.9, 0.95, 0.8])], gt)  # ranked: TP, FP (claimed), TP
    # precision 1, 1/2, 2/3 at recall 1/2, 1/2, 1 -> envelope 1, 2/3, 2/3 -> AP = 1/2 + 1/2 * 2/3
    assert top_duplicate.ap[25] == pytest.approx(0.5 + 0.5 * 2 / 3, abs=1e-4)
    last_duplicate = ap_mpjpe(preds, [np.array([0.9, 0.1, 0.8])], gt)
    assert last_duplicate.ap[25] == pytest.approx(1.0, abs=1e-4)
    assert last_duplicate.mpjpe == pytest.approx(20.0) and last_duplicate.recall_500 == 1.0


def test_ap_thresholds_and_frames_without_truth():
    gt = [_people(0.0), np.zeros((0, 15, 3))]
    preds = [_people(0.0) + 60.0 / np.sqrt(3), _people(500.0)]  # 60 mm off; a frame with no truth is skipped
    result = ap_mpjpe(preds, [np.array([0.9]), np.array([0.99])], gt)
    assert result.ap[25] == 0.0 and result.ap[50] == 0.0
    assert result.ap[75] == pytest.approx(1.0, abs=1e-4)
    assert result.recall[150] == pytest.approx(1.0, abs=1e-4)
    assert result.mpjpe == pytest.approx(60.0)


def test_ap_uses_only_visible_joints():
    gt = [_people(0.0)]
    pred = _people(0.0)
    pred[0, J["l_wrist"]] += [1500.0, 0.0, 0.0]
    vis = np.ones((1, 15), dtype=bool)
    vis[0, J["l_wrist"]] = False
    assert ap_mpjpe([pred], [np.ones(1)], gt, gt_visible=[vis]).mpjpe == pytest.approx(0.0)
    assert ap_mpjpe([pred], [np.ones(1)], gt).mpjpe == pytest.approx(100.0)


def _random_tracking(rng: np.random.Generator, frames: int = 30):
    """Three walkers, a noisy tracker that swaps, misses, fragments and hallucinates."""
    gt_ids, gt_joints, pred_ids, pred_joints = [], [], [], []
    ids = np.array([1, 2, 3])
    next_id = 10
    for t in range(frames):
        joints = np.stack([template_pose() + [400.0 * k + 10.0 * t, 30.0 * k, 0.0] for k in range(3)])
        present = rng.uniform(size=3) > 0.1
        gt_ids.append(np.array([1, 2, 3])[present])
        gt_joints.append(joints[present])
        if rng.uniform() < 0.15:
            ids = ids[rng.permutation(3)]
        if rng.uniform() < 0.1:
            ids = ids.copy()
            ids[rng.integers(3)] = next_id
            next_id += 1
        keep = rng.uniform(size=3) > 0.1
        p = joints + rng.normal(0, 70.0, joints.shape)
        pid = ids
        if rng.uniform() < 0.2:
            p = np.concatenate([p, joints[:1] + rng.normal(0, 100.0, (1, 15, 3))])
            pid = np.concatenate([ids, [99]])
            keep = np.concatenate([keep, [True]])
        pred_ids.append(pid[keep])
        pred_joints.append(p[keep])
    return gt_ids, gt_joints, pred_ids, pred_joints


def test_clear_mot_per_joint_matches_motmetrics():
    mm = pytest.importorskip("motmetrics")
    rng = np.random.default_rng(1)
    gt_ids, gt_joints, pred_ids, pred_joints = _random_tracking(rng)
    ours = tracking_scores(gt_ids, gt_joints, pred_ids, pred_joints, threshold_mm=150.0)
    host = mm.metrics.create()
    for j in range(15):
        acc = mm.MOTAccumulator(auto_id=True)
        for g, gj, p, pj in zip(gt_ids, gt_joints, pred_ids, pred_joints, strict=True):
            d = np.linalg.norm(gj[:, None, j] - pj[None, :, j], axis=-1)
            d[d > 150.0] = np.nan
            acc.update(g.tolist(), p.tolist(), d)
        summary = host.compute(acc, metrics=["mota", "idf1", "num_switches"], name="j")
        assert ours.per_joint_mota[j] == pytest.approx(float(summary["mota"].iloc[0]))
        assert ours.per_joint_idf1[j] == pytest.approx(float(summary["idf1"].iloc[0]))
        assert ours.per_joint_switches[j] == int(summary["num_switches"].iloc[0])
    assert ours.id_switches > 0 and ours.misses > 0 and ours.false_positives > 0


def test_one_identity_swap_costs_two_switches_per_joint():
    a, b = template_pose(), template_pose() + [2000.0, 0.0, 0.0]
    gt_ids = [np.array([1, 2])] * 4
    gt_joints = [np.stack([a, b])] * 4
    pred_ids = [np.array([7, 8]), np.array([7, 8]), np.array([8, 7]), np.array([8, 7])]
    scores = tracking_scores(gt_ids, gt_joints, pred_ids, gt_joints)
    assert scores.id_switches == 2 * 15
    assert scores.mota == pytest.approx(1 - 2 / 8)
    assert scores.idf1 == pytest.approx(0.5)

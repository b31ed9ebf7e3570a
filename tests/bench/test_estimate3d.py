"""The 3D benchmark's scoring on a small clean set: the numbers it prints must come from the predictions."""

from dataclasses import replace

import torch

from voxeltrack.bench.estimate3d import evaluate, held_out_set, table
from voxeltrack.checkpoint import load_weights
from voxeltrack.estimate import PoseEstimator
from voxeltrack.training.synthetic import Corruption


def test_a_clean_set_scores_well_and_the_table_prints_every_measure():
    jen, arn, _ = load_weights()
    data = held_out_set(num_frames=2, corruption=Corruption.clean())
    result = evaluate(PoseEstimator(jen, arn), data)
    assert result.recall_500 == 100.0
    assert result.pcp > 80.0 and result.ap[100] > 50.0
    head, _, row, _ = table([("clean", result)]).splitlines()
    assert head.split()[1:7] == ["AP25", "AP50", "AP100", "MPJPE", "rec500", "PCP3D"]
    assert f"{result.pcp:.1f}" in row.split()


def test_missed_people_count_against_pcp3d():
    """A detector that finds nobody: every true pose scores all its limbs wrong, not NaN."""
    jen, arn, _ = load_weights()
    data = held_out_set(num_frames=1, corruption=Corruption.clean())
    # Nobody in the heatmaps and nobody in the detections: since the refinement seeds people JEN gave no root
    # from the frame's detections, blank heatmaps alone no longer make a blind detector.
    blind = replace(
        data, scenes=tuple(replace(s, heatmaps=torch.zeros_like(s.heatmaps), detections=()) for s in data.scenes)
    )
    result = evaluate(PoseEstimator(jen, arn), blind)
    assert result.pcp == 0.0 and result.recall_500 == 0.0


def test_the_noise_reference_grows_with_the_noise_and_is_exact_without():
    from voxeltrack.bench.estimate3d import keypoint_noise_error

    data = held_out_set(num_frames=2)
    assert keypoint_noise_error(data, 0.0)[0] < 1e-6
    assert keypoint_noise_error(data, 0.3)[0] < keypoint_noise_error(data, 1.2)[0]

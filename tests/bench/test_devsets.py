"""The dev-set table: every figure it prints comes from the predictions on the set."""

import numpy as np

from voxeltrack.bench.devsets import (
    court_rig,
    dev_set,
    evaluate_ours,
    evaluate_triangulation,
    shelf_cameras,
    table,
)
from voxeltrack.checkpoint import load_weights
from voxeltrack.coverage import fit_space
from voxeltrack.estimate import PoseEstimator
from voxeltrack.training.synthetic import Corruption


def test_the_shelf_set_scores_both_methods_and_the_table_prints_them():
    cams = shelf_cameras(None)
    assert cams is not None  # the committed fixture
    data = dev_set("shelf", cams, num_frames=2)
    assert all(2 <= len(s.poses) <= 4 for s in data.scenes)
    jen, arn, _ = load_weights()
    ours = evaluate_ours(PoseEstimator(jen, arn), data, grouped=True)
    tri = evaluate_triangulation(data)
    lines = table([("shelf", "grouped", "ours", ours), ("shelf", "grouped", "triangulation", tri)]).splitlines()
    assert lines[0].split()[3:8] == ["AP25", "AP50", "MPJPE", "med", "p90"]
    assert f"{ours.mpjpe:.1f}" in lines[2].split() and f"{tri.failures.p90:.1f}" in lines[3].split()
    assert 0.0 <= tri.failures.misses <= 1.0 and np.isfinite(tri.mpjpe)


def test_clean_detections_are_triangulated_exactly_on_the_court():
    data = dev_set("court", court_rig(), num_frames=1, people=(10, 10), corruption=Corruption.clean())
    assert len(data.scenes[0].poses) >= 8
    result = evaluate_triangulation(data)
    assert result.failures.median < 1.0 and result.failures.misses == 0.0 and result.failures.ghosts == 0.0


def test_the_court_rig_is_eight_full_hd_cameras_around_it():
    cams = court_rig()
    assert len(cams) == 8 and all(c.image_size == (1920, 1080) for c in cams)
    space, _ = fit_space(cams)
    assert space.size[0] >= 28000 and space.size[1] >= 15000

"""Close groups over time: the sequences meet as they should, and the table prints what the run scored."""

import numpy as np
import pytest

from voxeltrack.bench.devsets import shelf_cameras
from voxeltrack.bench.groupseq import evaluate, group_sequence, table


def test_people_meet_within_a_metre_and_every_frame_has_detections():
    cams = shelf_cameras(None)
    assert cams is not None  # the committed fixture
    seq = group_sequence(cams, grouped=True, seed=0, num_frames=60)
    T, N = seq.truth.shape[:2]
    assert (T, N) == (60, 4)
    roots = seq.truth[:, :, 2, :2]
    gaps = np.linalg.norm(roots[:, :, None] - roots[:, None], axis=-1) + np.eye(N) * 1e9
    assert gaps.min() < 1000.0  # somebody stands next to somebody
    assert np.all(np.abs(roots - seq.space.center[:2]) < seq.space.size[:2] / 2)  # everyone inside the space
    assert all(len(d.frames) == T for d in seq.views)
    loose = group_sequence(cams, grouped=False, seed=0, num_frames=2)
    assert all(len(f.people) == 0 and sum(map(len, f.candidates)) > 0 for d in loose.views for f in d.frames.values())


def test_a_short_sequence_is_tracked_and_the_table_prints_its_scores():
    seq = group_sequence(shelf_cameras(None), grouped=True, seed=0, num_frames=8)
    result = evaluate(seq)
    assert result.failures.misses < 0.25 and result.failures.ghosts < 0.25
    assert result.num_ids >= 3 and result.tracking.num_objects > 0
    line = table([(seq.name, "grouped", result)]).splitlines()[2]
    assert f"{100 * result.tracking.mota:.1f}" in line.split() and f"{100 * result.pcp:.1f}" in line.split()


def test_the_continuity_stage_and_the_spike_filter_cut_the_tails_and_switches_of_ungrouped_close_groups():
    from voxeltrack.continuity import ContinuityConfig
    from voxeltrack.despike import DespikeConfig
    from voxeltrack.pipeline import PipelineConfig, load_estimator

    seq = group_sequence(shelf_cameras(None), grouped=False, seed=0, num_frames=40)
    estimator = load_estimator(PipelineConfig())

    def run(continuity: bool, despike: bool):
        cfg = PipelineConfig(continuity=ContinuityConfig(enabled=continuity), despike=DespikeConfig(enabled=despike))
        return evaluate(seq, cfg, estimator)

    off, continued, despiked = run(False, False), run(True, False), run(True, True)
    # Measured (December 24), continuity alone: joints over 100 mm 9.1% -> 5.4%, p90 65 -> 31 mm, ID switches
    # summed over joints 64 -> 40.
    assert continued.failures.over_100 < 0.9 * off.failures.over_100
    assert continued.failures.p90 < 0.75 * off.failures.p90
    assert continued.tracking.id_switches < 0.7 * off.tracking.id_switches
    # ... and the spike filter on top: 5.4% -> 3.0%, p90 31 -> 27 mm, switches 40 -> 2.
    assert despiked.failures.over_100 < 0.8 * continued.failures.over_100
    assert despiked.tracking.id_switches < 0.7 * continued.tracking.id_switches


def test_the_loss_breakdown_names_missed_extra_and_far_joints_and_id_changes():
    from voxeltrack.bench.groupseq import loss_breakdown
    from voxeltrack.training.sequences import template_pose

    a, b = template_pose(), template_pose() + np.array([2000.0, 0.0, 0.0])
    truth = [np.stack([a, b])] * 3
    far = a.copy()
    far[:3] += 400.0  # three joints of A's pose 690 mm off
    predicted = [
        np.stack([a, b]),  # frame 0: both right, ids 1 and 2
        np.stack([far, a + 300.0]),  # frame 1: B missed, a duplicate beside A, A's pose with three far joints
        np.stack([a, b]),  # frame 2: A's pose now carries id 3 (a new id took A up)
    ]
    ids = [np.array([1, 2]), np.array([1, 5]), np.array([3, 2])]
    loss = loss_breakdown(truth, predicted, ids)
    joints = 3 * 2 * 15
    assert (loss.missed, loss.extra, loss.far) == pytest.approx((15 / joints, 15 / joints, 3 / joints))
    assert loss.id_changes == 1

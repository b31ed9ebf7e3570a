"""The spike filter (despike.py): what turns back within the window moves, real motion and noise do not."""

import numpy as np
import pytest

from voxeltrack.despike import DespikeConfig, despike
from voxeltrack.skeleton import ROOT, J
from voxeltrack.training.sequences import template_pose

CFG = DespikeConfig()  # half window 2 (4 for weak joints), 100 mm


def _track(num: int = 5, step=(0.0, 0.0, 0.0)) -> np.ndarray:
    """(num, J, 3) a pose moving ``step`` mm a frame, with 5 mm of detector noise."""
    noise = np.random.default_rng(0).normal(0.0, 5.0, (num, *template_pose().shape))
    return template_pose()[None] + np.arange(num)[:, None, None] * np.asarray(step) + noise


def _centre(track: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    joints = track[2].copy()
    return joints, despike(joints, track[:2], track[3:], CFG)


def test_a_wrist_on_a_neighbour_for_one_frame_or_two_comes_back():
    for frames in ([2], [1, 2]):
        track = _track()
        truth = track[2].copy()
        track[frames, J["l_wrist"]] += np.array([0.0, 400.0, 0.0])  # on the neighbour's, then back
        joints, spikes = _centre(track)
        assert np.flatnonzero(spikes).tolist() == [J["l_wrist"]]
        assert np.linalg.norm(joints[J["l_wrist"]] - truth[J["l_wrist"]]) < 20.0


def test_a_hip_spike_moves_the_mid_hip_with_it():
    track = _track()
    track[2, J["r_hip"]] += np.array([300.0, 0.0, 0.0])
    joints, spikes = _centre(track)
    assert spikes[J["r_hip"]]
    np.testing.assert_allclose(joints[ROOT], 0.5 * (joints[J["l_hip"]] + joints[J["r_hip"]]))


@pytest.mark.parametrize("step", [(200.0, 0.0, 0.0), (150.0, -150.0, 80.0)])
def test_a_fast_motion_that_does_not_turn_back_is_left_alone(step):
    # 200 mm a frame (5 m/s at 25 fps), every joint moving one way through the window.
    track = _track(step=step)
    joints, spikes = _centre(track)
    assert not spikes.any()
    np.testing.assert_array_equal(joints, track[2])


def test_a_limb_that_moves_and_stays_is_left_alone():
    track = _track()
    track[2:, J["r_wrist"]] += np.array([0.0, 0.0, 500.0])  # an arm raised at the middle frame, held up
    joints, spikes = _centre(track)
    assert not spikes.any()


def test_nothing_moves_at_a_track_end_or_where_a_joint_is_unknown():
    track = _track()
    track[2, J["nose"]] += np.array([0.0, 300.0, 0.0])
    joints = track[2].copy()
    assert not despike(joints, track[:0], track[3:], CFG).any()  # no frame before it: its first frame
    track[0, J["nose"]] = np.nan
    joints = track[2].copy()
    assert not despike(joints, track[:2], track[3:], CFG).any()


def test_a_knee_few_views_place_is_taken_off_a_neighbour_for_four_frames_a_well_seen_one_is_not():
    track = _track(num=12)
    truth = track[4].copy()
    track[4:8, J["l_knee"]] += np.array([0.0, 350.0, 0.0])  # on the neighbour's knee for four frames, then back
    weak = np.zeros(len(truth), bool)
    weak[J["l_knee"]] = True
    for frame in range(4, 8):
        joints = track[frame].copy()
        spikes = despike(joints, track[:frame], track[frame + 1 :], CFG, weak)
        assert np.flatnonzero(spikes).tolist() == [J["l_knee"]], frame
        assert np.linalg.norm(joints[J["l_knee"]] - truth[J["l_knee"]]) < 30.0
        # The views place it (no joint weak): four frames are a motion, left as it is.
        joints = track[frame].copy()
        assert not despike(joints, track[:frame], track[frame + 1 :], CFG).any()
    # A weak knee raised and held from frame 4 on is a motion too.
    track = _track(num=12)
    track[4:, J["l_knee"]] += np.array([0.0, 0.0, 400.0])
    for frame in range(4, 8):
        assert not despike(track[frame].copy(), track[:frame], track[frame + 1 :], CFG, weak).any()


def test_settings_are_checked():
    with pytest.raises(ValueError, match="half_window"):
        DespikeConfig(half_window=0)
    with pytest.raises(ValueError, match="half_window"):
        DespikeConfig(half_window=3, weak_half_window=2)
    with pytest.raises(ValueError, match="jump_mm"):
        DespikeConfig(jump_mm=0.0)


def test_the_window_is_cut_to_a_quarter_second_each_side_at_low_frame_rates():
    assert CFG.at_frame_rate(25.0).half_window == 2 and CFG.at_frame_rate(25.0).enabled
    assert CFG.at_frame_rate(25.0).weak_half_window == 4
    assert CFG.at_frame_rate(7.5).half_window == 1 and CFG.at_frame_rate(7.5).enabled
    assert CFG.at_frame_rate(7.5).weak_half_window == 1 and CFG.at_frame_rate(12.0).weak_half_window == 3
    assert not CFG.at_frame_rate(3.0).enabled

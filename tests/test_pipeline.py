"""The serial part of the pipeline (``serial.track_frame``): who may start a track, and what the record keeps."""

import numpy as np

from voxeltrack.occlusion import occlusion
from voxeltrack.pipeline import PipelineConfig
from voxeltrack.poses import Poses3D
from voxeltrack.serial import FrameEstimate, Serial, flush_frames, track_frame
from voxeltrack.skeleton import NUM_JOINTS, J
from voxeltrack.training.sequences import template_pose
from voxeltrack.training.synthetic import random_rig


def _estimate(frame: int, xs: list[float], supported: list[bool], cameras) -> FrameEstimate:
    joints = np.stack([template_pose() + np.array([x, 0.0, 0.0]) for x in xs])
    poses = Poses3D(joints=joints, scores=np.full(len(xs), 0.9))
    return FrameEstimate(
        frame=frame,
        poses=poses,
        root_peaks=joints[:, 2],
        root_scores=poses.scores,
        voxel_index=np.zeros((0, 3), np.int16),
        voxel_value=np.zeros(0, np.float16),
        voxel_joint=np.zeros(0, np.uint8),
        occlusion=occlusion(poses, cameras),
        view_features=None,
        timings_ms={},
        support=np.full((len(xs), NUM_JOINTS), 4),
        joint_points={},
        supported=np.array(supported),
    )


def test_a_pose_without_support_continues_a_track_but_never_starts_one():
    cameras = random_rig(np.random.default_rng(0), num_cameras=4)
    cfg = PipelineConfig()
    serial = Serial.start(cfg, 25.0)
    records = []
    for t in range(6):  # a person tracked for six frames, and an unsupported pose 3 m away all along
        records += track_frame(serial, _estimate(t, [0.0, 3000.0], [True, False], cameras))
    # The person's support fails for a frame: their track goes on.
    records += track_frame(serial, _estimate(6, [20.0], [False], cameras))
    records += flush_frames(serial)
    assert [r.frame for r in records] == list(range(7))
    # The unsupported pose starts nothing and is never recorded.
    assert [r.track_ids.tolist() for r in records] == [[1]] * 7


def test_a_person_who_walks_in_is_recorded_from_their_first_frame_and_a_one_frame_ghost_nowhere():
    cameras = random_rig(np.random.default_rng(0), num_cameras=4)
    cfg = PipelineConfig()  # confirm_frames 3: a track started after frame 0 is tentative for two frames
    serial = Serial.start(cfg, 25.0)
    # A in every frame; B walks in at frame 3 and stays; a ghost 3 m away in frame 5 only.
    scene = {t: [0.0] + [3000.0] * (t >= 3) + [-3000.0] * (t == 5) for t in range(8)}
    records = []
    for t, xs in scene.items():
        got = track_frame(serial, _estimate(t, xs, [True] * len(xs), cameras))
        # Each frame's record comes four frames late: the spike filter's window for weakly seen joints, longer
        # than confirm_frames - 1.
        assert serial.lag == 4
        assert [r.frame for r in got] == ([t - 4] if t >= 4 else [])
        records += got
    records += flush_frames(serial)
    assert [r.frame for r in records] == list(range(8))
    ids = [r.track_ids.tolist() for r in records]
    assert ids == [[1]] * 3 + [[1, 2]] * 5  # B from frame 3 on, one id; the ghost's track (id 3) nowhere
    walk_in = records[3]
    np.testing.assert_allclose(walk_in.poses.joints[1], template_pose() + [3000.0, 0.0, 0.0])  # as estimated
    assert walk_in.occlusion_weights.shape == (2, 4) and walk_in.linking["ids"] == [1, 2]
    assert walk_in.linking["backfilled"] == [1] and walk_in.linking["tentative"] == [2]
    assert records[4].linking["backfilled"] == [1]  # its second frame, also named by frame 5
    assert records[5].linking["confirmed"] == [2] and records[5].linking["backfilled"] == []
    assert records[5].linking["tentative"] == [3] and records[6].linking["retired"] == [3]


def test_a_joint_that_jumps_to_a_neighbour_for_a_frame_is_recorded_where_its_track_had_it():
    cameras = random_rig(np.random.default_rng(0), num_cameras=4)
    cfg = PipelineConfig()
    serial = Serial.start(cfg, 25.0)
    wrist = J["l_wrist"]
    records = []
    for t in range(7):
        est = _estimate(t, [0.0, 1500.0], [True, True], cameras)
        if t == 3:  # the first person's wrist on the second person's for one frame (all views agreeing)
            est.poses.joints[0, wrist] = est.poses.joints[1, wrist]
        records += track_frame(serial, est)
    records += flush_frames(serial)
    assert [r.frame for r in records] == list(range(7))
    spiked = records[3]
    np.testing.assert_allclose(spiked.poses.joints[0], template_pose())
    assert spiked.linking["despiked"] == [[wrist], []]
    np.testing.assert_allclose(spiked.linking["despiked_from"][0][0], template_pose()[wrist] + [1500.0, 0.0, 0.0])
    assert all(r.linking["despiked"] == [[], []] for r in records if r.frame != 3)

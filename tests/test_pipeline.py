"""The serial part of the pipeline (``pipeline.track_frame``): who may start a track, and what the record keeps."""

import numpy as np

from voxeltrack.occlusion import occlusion
from voxeltrack.pipeline import FrameEstimate, PipelineConfig, Serial, track_frame
from voxeltrack.poses import Poses3D
from voxeltrack.skeleton import NUM_JOINTS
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
    for t in range(6):  # a person tracked for six frames, and an unsupported pose 3 m away all along
        record = track_frame(serial, _estimate(t, [0.0, 3000.0], [True, False], cameras), cfg)
        assert record.track_ids.tolist() == [1]  # the unsupported one starts nothing and is not recorded
    # The person's support fails for a frame: their track goes on.
    record = track_frame(serial, _estimate(6, [20.0], [False], cameras), cfg)
    assert record.track_ids.tolist() == [1]

"""The scene's geometry and the frame join, without a browser: where cameras, voxels and joints land, and how
corrected tracks meet the stored records."""

from __future__ import annotations

import numpy as np

from app.frame_view import frame_view
from app.overlays import overlay_rgba
from app.scene_draw import _TURBO, SceneFrame, _wxyz, skeletons, voxel_cloud
from app.synthetic_session import SyntheticScene
from voxeltrack.edits import delete, relabel
from voxeltrack.io.results import FrameRecord
from voxeltrack.overlay import track_rgb
from voxeltrack.poses import Poses3D
from voxeltrack.tracks import NO_TRACK, FrameTracks


def _matrix(wxyz: np.ndarray) -> np.ndarray:
    w, x, y, z = wxyz
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def test_quaternion_round_trips_rotations_of_every_kind():
    rng = np.random.default_rng(0)
    for _ in range(200):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        R = _matrix(q)
        np.testing.assert_allclose(_matrix(_wxyz(R)), R, atol=1e-9)
    for R in (np.eye(3), np.diag([1.0, -1, -1]), np.diag([-1.0, 1, -1]), np.diag([-1.0, -1, 1])):
        np.testing.assert_allclose(_matrix(_wxyz(R)), R, atol=1e-9)


def test_camera_pose_puts_the_frustum_at_the_camera_looking_along_its_axis(scene: SyntheticScene):
    sf = SceneFrame(scene.space)
    target = sf.points(np.array([0.0, 0.0, 900.0]))  # every synthetic camera looks at this point
    for cam in scene.cameras:
        wxyz, position = sf.camera_pose(cam)
        np.testing.assert_allclose(position, sf.points(cam.center), atol=1e-6)
        forward = _matrix(wxyz)[:, 2]  # OpenCV z axis of the camera, in the scene
        to_target = (target - position) / np.linalg.norm(target - position)
        np.testing.assert_allclose(forward, to_target, atol=1e-5)


def test_scene_frame_is_the_space_in_metres_with_the_floor_at_zero(scene: SyntheticScene):
    sf = SceneFrame(scene.space)
    floor = scene.space.center - np.array([0.0, 0.0, scene.space.size[2] / 2])  # z-up world
    np.testing.assert_allclose(sf.points(floor), [0.0, 0.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(sf.points(floor + [1000.0, -500.0, 1800.0]), [1.0, -0.5, 1.8], atol=1e-6)


def _record(scene: SyntheticScene, t: int, *, ids=(0, 1), voxels: int = 0) -> FrameRecord:
    joints = scene.joints[t]
    index = np.stack(np.unravel_index(np.arange(voxels) * 37, scene.space.shape), axis=1)
    return FrameRecord(
        frame=t,
        poses=Poses3D(joints=joints, scores=np.array([0.9, 0.8])[: len(joints)]),
        track_ids=np.array(ids),
        voxel_index=index,
        voxel_value=np.linspace(0.2, 1.0, voxels),
        voxel_joint=np.arange(voxels) % 15,
    )


def test_voxel_cloud_puts_voxel_centres_where_the_space_says(scene: SyntheticScene):
    record = _record(scene, 0, voxels=300)
    view = frame_view(record, record.frame_tracks())
    sf = SceneFrame(scene.space)
    cloud = voxel_cloud(view, sf, joint=None, limit=10_000)
    placed = cloud.points.astype(np.float64) * np.array(cloud.scale) + np.array(cloud.offset)
    expected = sf.points(scene.space.index_to_world(record.voxel_index.astype(np.float64)))
    np.testing.assert_allclose(placed, expected, atol=1e-5)
    assert cloud.colors.shape == (300, 3) and cloud.colors.dtype == np.uint8
    assert tuple(cloud.colors[-1]) == tuple(_TURBO[255]) and tuple(cloud.colors[0]) == tuple(_TURBO[14])
    assert voxel_cloud(view, sf, joint=None, limit=50).points.shape == (50, 3)
    assert voxel_cloud(view, sf, joint=3, limit=10_000).points.shape[0] == 20  # every 15th voxel has joint 3
    high = voxel_cloud(view, sf, joint=None, limit=10_000, min_value=0.6)
    assert high.points.shape[0] == int((record.voxel_value >= 0.6).sum()) < 300


def test_frame_view_follows_relabels_drops_deleted_people_and_keeps_untracked(scene: SyntheticScene):
    from voxeltrack.tracks import Tracks

    record = _record(scene, 1)
    tracks = Tracks((FrameTracks.empty(0), record.frame_tracks()))
    view = frame_view(record, relabel(tracks, 1, 9).frame(1))
    assert view.ids.tolist() == [0, 9] and view.rows.tolist() == [0, 1]
    view = frame_view(record, delete(tracks, 0).frame(1))
    assert view.ids.tolist() == [1] and view.rows.tolist() == [1]
    untracked = _record(scene, 1, ids=(0, -1))
    view = frame_view(untracked, untracked.frame_tracks())
    assert view.ids.tolist() == [0, NO_TRACK] and view.rows.tolist() == [0, 1]


def test_skeletons_are_person_major_with_the_selected_track_highlighted(scene: SyntheticScene):
    record = _record(scene, 2)
    view = frame_view(record, record.frame_tracks())
    sk = skeletons(view, SceneFrame(scene.space), selected=1)
    assert sk.joint_positions.shape == (30, 3) and sk.bones.shape == (28, 2, 3)
    assert tuple(sk.joint_colors[0]) == track_rgb(0) and tuple(sk.joint_colors[15]) != track_rgb(1)
    assert sk.joint_scales[15] > sk.joint_scales[0]  # selected joints drawn larger
    assert sk.labels == ("#0", "#1  (selected)")


def test_overlay_paints_nothing_without_occlusion_and_colours_people_with_it(scene: SyntheticScene):
    from voxeltrack.occlusion import occlusion

    record = _record(scene, 0)
    view = frame_view(record, record.frame_tracks())
    sizes = tuple(c.image_size for c in scene.cameras)
    assert overlay_rgba(view, 0, sizes)[..., 3].max() == 0  # the record holds no occlusion
    occ = occlusion(record.poses, scene.cameras)
    record = FrameRecord(
        frame=0,
        poses=record.poses,
        track_ids=record.track_ids,
        occlusion_weights=occ.weights,
        occlusion_boxes=occ.boxes,
        occlusion_depth=occ.depth,
    )
    rgba = overlay_rgba(frame_view(record, record.frame_tracks()), 0, sizes)
    colours = {tuple(c) for c in rgba[rgba[..., 3] > 0][:, :3]}
    assert colours == {track_rgb(0), track_rgb(1)}

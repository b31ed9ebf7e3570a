from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from tests.io.rig_fixtures import SHARED, ring_rig
from voxeltrack.camera import Camera, visible
from voxeltrack.coverage import check_rig, fit_space, outside_the_space, space_rotation
from voxeltrack.io.calibration import load_calibration
from voxeltrack.io.detections import detections_from_arrays
from voxeltrack.volume import Space

FIXTURES = Path(__file__).resolve().parent / "fixtures"
M = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])  # z-up world -> Panoptic's y-down world


def _box(lo, hi, n: int = 5) -> np.ndarray:
    axes = [np.linspace(a, b, n) for a, b in zip(lo, hi, strict=True)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)


@pytest.mark.parametrize("up", ["+z", "-y", "+x", "-z"])
def test_space_rotation_is_a_rotation_whose_z_is_up(up):
    from voxeltrack.io.calibration import up_vector

    R = space_rotation(up_vector(up))
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    np.testing.assert_allclose(R[:, 2], up_vector(up))


def test_ring_rig_space_is_centred_rounded_and_tall_enough():
    space, report = fit_space(ring_rig())
    np.testing.assert_allclose(space.R_world_space, np.eye(3))
    lo, hi = space.center - space.size / 2, space.center + space.size / 2
    assert np.all(np.abs(np.round(lo[:2] / 500) * 500 - lo[:2]) < 1e-6)  # floor extents on a 0.5 m grid
    assert lo[2] < 0 < 2000 < hi[2] and 2000 <= space.size[2] <= 2600
    assert space.contains(_box([-1500, -1500, 0], [1500, 1500, 1900])).all()  # the ring's middle
    assert not space.contains(np.array([[0.0, 0.0, 3000.0]])).any()  # the cameras hang above it
    assert "capture space fitted from 4 cameras" in report and "up +z" in report


def test_y_down_world_gets_the_same_space_turned():
    rig = ring_rig()
    turned = [Camera(c.name, c.K, c.R @ M.T, c.t, c.image_size, dist=c.dist) for c in rig]  # world X' = M X
    space, _ = fit_space(rig, up="+z")
    space_y, _ = fit_space(turned, up="-y")
    np.testing.assert_allclose(space_y.R_world_space[:, 2], [0.0, -1.0, 0.0])
    np.testing.assert_allclose(space_y.center, M @ space.center, atol=1e-6)
    np.testing.assert_allclose(np.sort(space_y.size), np.sort(space.size))
    points = _box([-1500, -1500, 0], [1500, 1500, 1900])
    assert space_y.contains(points @ M.T).all()
    assert fit_space(turned)[0].R_world_space[:, 2] @ np.array([0.0, -1.0, 0.0]) == pytest.approx(1.0)


def test_shelf_space_holds_the_area_people_use():
    cams = load_calibration(FIXTURES / "shelf_calibration.json").cameras
    space, _ = fit_space(cams)
    # Shelf's actors stay within about x, y in [-1.5, 2.5] m (and this space should not be a stadium).
    assert space.contains(_box([-1500, -1500, 0], [2500, 2500, 1900])).all()
    assert space.size[0] * space.size[1] < 10_000.0**2


@pytest.mark.parametrize("name", ["shelf", "campus"])
@pytest.mark.skipif(not (SHARED / "fixtures").exists(), reason="shared data not present")
def test_fitted_space_holds_every_ground_truth_joint(name):
    folder = SHARED / "fixtures" / f"{name}_3frames"
    cams = load_calibration(folder / f"calibration_{name}.json").cameras
    space, _ = fit_space(cams)
    joints = np.load(folder / "actorsGT.npy").reshape(-1, 3) * 1000.0  # metres -> mm
    joints = joints[np.all(np.isfinite(joints), axis=1)]
    assert len(joints) > 0 and space.contains(joints).all()


@pytest.mark.skipif(not (SHARED / "panoptic_demo").exists(), reason="shared data not present")
def test_panoptic_space_is_y_down_around_the_dome_centre():
    calib = load_calibration(
        SHARED / "panoptic_demo" / "camera_parameters.json",
        cameras=["00_03", "00_06", "00_12", "00_13", "00_23"],
    )
    space, report = fit_space(calib.cameras, up=calib.up_axis)
    assert "up -y" in report
    np.testing.assert_allclose(space.R_world_space[:, 2], [0.0, -1.0, 0.0])
    # People stand near the dome's centre: feet at y = 0, heads at y = -1.8 m (y points down).
    assert space.contains(_box([-1000, -1800, -1000], [1000, 0, 1000])).all()
    assert check_rig(calib.cameras, space) == []


def test_qualisys_demo_space_holds_its_origin():
    cams = load_calibration(FIXTURES / "pose2sim_multiperson_calib.qca.txt").cameras
    space, _ = fit_space(cams)
    assert space.contains(_box([-1000, -1000, 0], [1000, 1000, 1800])).all()
    assert check_rig(cams, space) == []


# --- check_rig ----------------------------------------------------------------------------------------


def test_a_sound_rig_has_no_warnings():
    rig = ring_rig()
    assert check_rig(rig, fit_space(rig)[0]) == []


def test_a_rig_in_cm_read_as_mm_is_flagged():
    small = [replace(c, t=c.t / 10) for c in ring_rig()]
    warnings = check_rig(small)
    assert len(warnings) == 1 and "look" in warnings[0] and "in cm" in warnings[0]
    far = [replace(c, t=c.t * 1000) for c in ring_rig()]
    assert "km from their centroid" in check_rig(far)[0]


def test_a_camera_facing_away_is_named():
    rig = ring_rig()
    turn = np.diag([-1.0, 1.0, -1.0])  # about the camera's y axis by 180 degrees
    R = turn @ rig[2].R
    rig[2] = Camera(rig[2].name, rig[2].K, R, -R @ rig[2].center, rig[2].image_size)
    space = Space.with_voxel_size([0, 0, 1000], [4000, 4000, 2000], 62.5)
    warnings = check_rig(rig, space)
    assert len(warnings) == 1 and "camera '2' faces away from the capture space" in warnings[0]


def test_an_up_axis_that_lays_people_down_is_flagged():
    rig = ring_rig()
    sideways = Space.with_voxel_size([0, 0, 1000], [4000, 4000, 2000], 62.5, R_world_space=space_rotation([1, 0, 0]))
    warnings = check_rig(rig, sideways)
    assert any("people would lie down" in w and "suggest up is +z" in w for w in warnings)


def test_detections_outside_the_image_are_flagged():
    rig = ring_rig(2)
    inside = np.array([[[100.0, 100.0, 0.9]] * 15])
    outside = np.array([[[700.0, 100.0, 0.9]] * 15])  # the images are 640 wide
    dets = {
        "0": detections_from_arrays("0", (640, 480), {0: inside}),
        "1": detections_from_arrays("1", (640, 480), {0: outside, 1: inside}),
    }
    warnings = check_rig(rig, None, dets)
    assert warnings == ["camera '1': 15 of 30 detected points lie outside its 640x480 image"]


# Where the Pose2Sim demo's person at the back stands (her two-view joints, docs/benchmarks.md "Pose2Sim demo videos"):
# a person's box around her root, seen by the first two cameras only.
_BACK_OF_QUALISYS_DEMO = ([-4700, 100, 0], [-4100, 700, 1800])


def test_a_narrower_ray_angle_takes_in_a_person_two_cameras_see_from_close_directions():
    cams = load_calibration(FIXTURES / "pose2sim_multiperson_calib.qca.txt").cameras
    person = _box(*_BACK_OF_QUALISYS_DEMO)
    root = np.array([-4400.0, 400.0, 900.0])
    seen = [bool(visible(c, torch.from_numpy(root[None])).numpy()[0]) for c in cams]
    assert seen == [True, True, False, False]
    a, b = cams[0].center - root, cams[1].center - root
    angle = np.degrees(np.arccos(a @ b / np.linalg.norm(a) / np.linalg.norm(b)))
    assert 20.0 < angle < 30.0
    assert not fit_space(cams)[0].contains(person).any()
    space, report = fit_space(cams, min_ray_angle_deg=20.0)
    assert space.contains(person).all() and "two >= 20 deg apart" in report
    assert check_rig(cams, space) == []


@pytest.mark.parametrize("turned", [False, True])
def test_someone_beyond_a_wall_is_named_once_a_fifth_of_the_frames_show_them(turned):
    # A 6 x 4 m space; a root peak 150 mm inside its x = -3.5 m wall that no track holds, beside a tracked person
    # in the middle. In a y-down world (Panoptic's) the same space and people, turned: the same wall.
    R = space_rotation(np.array([0.0, -1.0, 0.0])) if turned else np.eye(3)
    space = Space.with_voxel_size(R @ np.array([-500.0, 0.0, 1000.0]), np.array([6000.0, 4000.0, 2500.0]), 200.0)
    space = replace(space, R_world_space=R)
    person = np.array([[0.0, 0.0, 900.0]]) @ R.T  # space frame about the origin -> world
    wall = np.array([[-3350.0, 300.0, 800.0]]) @ R.T
    both = np.concatenate([person, wall])

    def frames(with_wall: int, total: int = 100, held: bool = False):
        for f in range(total):
            peaks = both if f < with_wall else person
            roots = both if held else person
            yield peaks, roots

    line = outside_the_space(frames(30), space)
    assert line is not None and "30 of 100 frames" in line and "x = -3.5 m" in line
    assert outside_the_space(frames(10), space) is None  # a ghost now and then
    assert outside_the_space(frames(30, held=True), space) is None  # a tracked person near the wall
    assert outside_the_space(frames(4, total=10), space) is None  # fewer than five frames
    assert outside_the_space(((np.zeros((0, 3)), np.zeros((0, 3))) for _ in range(20)), space) is None

"""The triangulation reference: clean grouped detections give back the true poses."""

from dataclasses import replace
from pathlib import Path

import numpy as np

from voxeltrack.baselines import triangulate_people
from voxeltrack.coverage import fit_space
from voxeltrack.failures import failure_scores
from voxeltrack.io.calibration import load_calibration
from voxeltrack.io.detections import FrameDetections
from voxeltrack.skeleton import FLIP
from voxeltrack.training.synthetic import Corruption, Placement, make_scene

FIXTURE = Path(__file__).parent / "fixtures" / "shelf_calibration.json"


def _scene(seed: int, num_people: int = 3):
    cams = [replace(c, image_size=(1032, 776)) for c in load_calibration(FIXTURE).cameras]
    space, _ = fit_space(cams)
    scene = make_scene(
        np.random.default_rng(seed),
        cams,
        space,
        num_people=num_people,
        corruption=Corruption.clean(),
        placement=Placement.close_groups(),
    )
    return cams, scene


def test_clean_close_people_are_recovered_each_once():
    for seed in range(3):
        cams, scene = _scene(seed)
        poses = triangulate_people(cams, scene.detections)
        s = failure_scores([poses.joints], [scene.poses])
        assert len(poses) == len(scene.poses)
        assert s.misses == 0.0 and s.duplicates == 0.0 and s.ghosts == 0.0 and s.confusion == 0.0
        # Joints that fewer than two views see are filled from a neighbour: the median is exact.
        assert s.median < 1.0


def test_a_view_with_the_person_mirrored_is_swapped_back():
    cams, scene = _scene(0, num_people=1)
    views = list(scene.detections)
    views[0] = FrameDetections(people=views[0].people[:, list(FLIP)], candidates=views[0].candidates)
    poses = triangulate_people(cams, views)
    error = np.linalg.norm(poses.joints[0] - scene.poses[0], axis=-1)
    assert np.median(error) < 1.0 and len(poses) == 1


def test_nothing_detected_gives_no_pose():
    cams, _ = _scene(0)
    assert len(triangulate_people(cams, [FrameDetections() for _ in cams])) == 0

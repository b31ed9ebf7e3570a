from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np

from voxeltrack.demo import pose2sim_session
from voxeltrack.volume import Space

FIXTURES = Path(__file__).resolve().parent / "fixtures"


def test_pose2sim_session_states_a_space_that_holds_the_person_at_the_back(tmp_path):
    demo = tmp_path / "demo"
    (demo / "calibration").mkdir(parents=True)
    shutil.copyfile(FIXTURES / "pose2sim_multiperson_calib.qca.txt", demo / "calibration" / "Calib.qca.txt")
    folder = pose2sim_session(tmp_path / "session", demo)
    meta = json.loads((folder / "session.json").read_text())
    space = Space.with_voxel_size(meta["space"]["center"], meta["space"]["size"], 62.5)  # z-up, as the calibration
    # A person's box round the root her two-view joints give (docs/benchmarks.md, "Pose2Sim demo videos"), 0.9 m
    # beyond the wall of the space fitted at the default ray angle; and the mat the others use.
    back = [[x, y, z] for x in (-4700, -4100) for y in (100, 700) for z in (0, 1800)]
    mat = [[x, y, z] for x in (-1000, 1000) for y in (-1000, 1000) for z in (0, 1800)]
    assert space.contains(np.array(back, float)).all() and space.contains(np.array(mat, float)).all()

"""Stand-ins for ``voxeltrack.pipeline.run_session`` (same signature) used to exercise the job machinery:
one that writes a results store quickly, one whose store puts someone at the space's wall, one slow enough to
cancel, one that fails on bad input, one that stalls mid-run."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from app.synthetic_session import SyntheticScene, make_walking_scene, write_results
from voxeltrack.errors import VoxelTrackError


def _scene(session) -> SyntheticScene:
    """Two people walking, seen by the session's own cameras."""
    scene = make_walking_scene(views=len(session.cameras), people=2, frames=session.num_frames)
    return SyntheticScene(cameras=tuple(session.cameras), joints=scene.joints, space=scene.space)


def quick(session, out_dir: Path, *, progress=None, should_stop=None) -> Path:
    scene = _scene(session)
    for t in range(session.num_frames):
        if progress is not None:
            progress("frames", t + 1, session.num_frames)
    write_results(out_dir, scene, session=session.name, voxels=200)
    return out_dir / "tracks.json"


def walled(session, out_dir: Path, *, progress=None, should_stop=None) -> Path:
    """``quick``'s results with, in every frame, a root peak no track holds 100 mm inside the space's +x wall:
    what a run records of someone standing beyond that wall."""
    scene = _scene(session)
    space = scene.space
    stray = space.center + space.R_world_space @ np.array([space.size[0] / 2 - 100.0, 0.0, 0.0])
    write_results(out_dir, scene, session=session.name, voxels=200, stray_peaks=stray[None])
    return out_dir / "tracks.json"


def slow(session, out_dir: Path, *, progress=None, should_stop=None) -> Path:
    for t in range(600):
        if should_stop is not None and should_stop():
            raise KeyboardInterrupt  # the pipeline stops however it likes; the worker reports "cancelled"
        if progress is not None:
            progress("frames", t, 600)
        time.sleep(0.05)
    return quick(session, out_dir, progress=progress, should_stop=should_stop)


def broken(session, out_dir: Path, *, progress=None, should_stop=None) -> Path:
    raise VoxelTrackError(session.root / "detections" / "0.json", "frame 2: 'people' must be a list")


def pipeline(session, out_dir: Path, *, progress=None, should_stop=None, execution=None) -> Path:
    """The real pipeline, with the weights named by VOXELTRACK_TEST_WEIGHTS (where the shipped ones are not
    there yet, the tests make untrained ones: the run's machinery is what they test)."""
    import os

    from voxeltrack.pipeline import PipelineConfig, run_session

    weights = os.environ.get("VOXELTRACK_TEST_WEIGHTS")
    config = PipelineConfig(weights=Path(weights) if weights else None)
    return run_session(session, out_dir, config=config, progress=progress, should_stop=should_stop, execution=execution)


def stalling(session, out_dir: Path, *, progress=None, should_stop=None) -> Path:
    """Stages part of a results store beside ``out_dir`` as the results writer does, then waits to be
    stopped (or killed): the state a hard crash mid-run leaves on disk."""
    from voxeltrack.io.atomic import temp_sibling

    staging = temp_sibling(out_dir)
    staging.mkdir()
    (staging / "frames.part").write_bytes(b"\0" * 650_000)
    (out_dir / "tracks.json.part").write_bytes(b"{")
    for t in range(6000):
        if should_stop is not None and should_stop():
            raise KeyboardInterrupt
        if progress is not None:
            progress("frames", t, 6000)
        time.sleep(0.05)
    raise RuntimeError("stalling: never meant to finish")

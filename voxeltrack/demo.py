"""A synthetic session on disk: people walking, crossing and meeting, seen by a camera ring, with corrupted
2D detections in the native format (CONTRACT.md sections 1-2) and their ground truth beside them.

It needs no download, so it is the demo that always works, and the end-to-end tests' fixture.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from .camera import project
from .coverage import fit_space
from .io.calibration import load_calibration, save_calibration
from .io.detections import Detections, FrameDetections, save_detections
from .io.session import write_session_json
from .progress import ProgressPrinter
from .skeleton import NUM_JOINTS
from .tracks import FrameTracks, Tracks, write_tracks
from .training.sequences import SequenceConfig, make_sequence, place_bodies
from .training.synthetic import Corruption, corrupt, sample_poses
from .training.synthetic.cameras import RigArrays


def write_synthetic_session(
    folder: str | Path,
    *,
    num_frames: int = 60,
    num_people: int = 4,
    num_cameras: int = 5,
    seed: int = 0,
    corruption: Corruption | None = None,
) -> Path:
    """Write SESSION/{session.json, calibration.json, detections/<cam>.json, ground_truth.json}; returns it.

    The people's motion comes from ``sequences.make_sequence`` (smooth walks, meetings, crossings); their bodies
    are the pose sampler's, so limbs move as well. ground_truth.json is a tracks.json of the true poses
    (ids = person index + 1) of the people inside the space.
    """
    folder = Path(folder)
    config = SequenceConfig(num_people=num_people, num_frames=num_frames, num_cameras=num_cameras)
    seq = make_sequence(config, seed=seed)
    rng = np.random.default_rng(seed + 1)
    corruption = corruption or Corruption.default()
    # Replace the sequence's rigid template by sampled bodies (one per person, kept for the whole clip) placed
    # at the sequence's roots and headings: poses vary between people, motion stays the sequence's.
    bodies = sample_poses(rng, num_people, activities="standing")
    world = place_bodies(bodies, seq.positions)  # (T, N, J, 3)

    cameras = seq.cameras
    rig = RigArrays.of(cameras)
    image_sizes = rig.image_size
    per_cam: list[dict[int, FrameDetections]] = [{} for _ in cameras]
    gt_frames = []
    for t in range(num_frames):
        inside = np.flatnonzero(seq.inside[t])
        pts = torch.from_numpy(world[t, inside].reshape(-1, 3))
        projected = [project(cam, pts) for cam in cameras]
        pixels = torch.stack([p for p, _ in projected]).numpy().reshape(len(cameras), len(inside), NUM_JOINTS, 2)
        depth = torch.stack([d for _, d in projected]).numpy().reshape(len(cameras), len(inside), NUM_JOINTS)
        _, _, in_view = rig.project(world[t, inside].reshape(-1, 3))
        in_view = in_view.reshape(len(cameras), len(inside), NUM_JOINTS)
        det = corrupt(
            rng,
            corruption,
            pixels,
            depth,
            in_view,
            image_sizes=image_sizes,
            heatmap_scale=np.full((len(cameras), 2), 4.0),
        )
        for v in range(len(cameras)):
            kp = det.keypoints[v]  # (P, J, 3)
            people = kp[(kp[..., 2] > 0).sum(-1) >= 3]  # a detector reports people with a few joints
            per_cam[v][t] = FrameDetections(people=people)
        gt_frames.append(FrameTracks(t, inside + 1, np.ones(len(inside)), world[t, inside]))

    folder.mkdir(parents=True, exist_ok=True)
    save_calibration(folder / "calibration.json", cameras, format="voxelpose")
    (folder / "detections").mkdir(exist_ok=True)
    for v, cam in enumerate(cameras):
        save_detections(folder / "detections" / f"{cam.name}.json", Detections(cam.name, cam.image_size, per_cam[v]))
    side = config.space_mm + 1000.0
    space = ([0.0, 0.0, 1000.0], [side, side, 2000.0])
    write_session_json(folder, name=folder.name, frame_rate=config.fps, first_frame=0, space=space)
    write_tracks(folder / "ground_truth.json", Tracks(tuple(gt_frames)))
    return folder


# The Pose2Sim demo's person at the back stands where only its first two cameras see her, their rays 24 degrees
# apart (their two-view joints put her root 0.6-1 m beyond the wall of the space fitted at the default 30): JEN
# put her root on that wall, ARN's pose there lay about 1 m from her, the refinement's tree placed at most two of its
# joints and dropped it as a ghost in all 97 frames it had her. Fitted at 22 degrees (8 x 4 m rather than 6 x 4, her
# root 1 m inside the wall) her track holds 99 frames; at 20 (8.5 m) 74, JEN's root for her moving with its grid
# (docs/benchmarks.md, "Pose2Sim demo videos").
POSE2SIM_RAY_ANGLE_DEG = 22.0


def pose2sim_session(folder: str | Path, demo_dir: str | Path, *, num_frames: int | None = None) -> Path:
    """A session folder for the Pose2Sim multi-person demo (fetched by ``frontend2d.fetch``): its four videos
    and its Qualisys calibration, copied in (hard links where possible), and the capture space fitted to its
    cameras at ``POSE2SIM_RAY_ANGLE_DEG`` in session.json."""
    import os
    import shutil

    folder, demo_dir = Path(folder), Path(demo_dir)
    (folder / "videos").mkdir(parents=True, exist_ok=True)
    for src in sorted((demo_dir / "videos").glob("cam*.mp4")):
        dst = folder / "videos" / src.name
        if not dst.exists():
            try:
                os.link(src, dst)
            except OSError:
                shutil.copyfile(src, dst)
    calib = demo_dir / "calibration" / "Calib.qca.txt"
    if not (folder / calib.name).exists():
        shutil.copyfile(calib, folder / calib.name)
    calibration = load_calibration(folder / calib.name)
    space, _ = fit_space(calibration.cameras, up=calibration.up_axis, min_ray_angle_deg=POSE2SIM_RAY_ANGLE_DEG)
    write_session_json(folder, name="pose2sim-demo", frame_rate=60.0, first_frame=0, space=(space.center, space.size))
    return folder


def prepare_demo_sessions(
    sessions_dir: str | Path, *, synthetic_only: bool = False, run: bool = True, cache_dir: Path | None = None
):
    """Write the demo sessions into ``sessions_dir`` and run them (once: existing results are kept). The
    downloaded demo and the 2D model come from ``cache_dir`` (default ``paths.default_cache_dir()``).

    Yields one line per step for the caller to show.
    """
    from functools import partial

    from .frontend2d.fetch import ensure_pose2sim_demo
    from .io.session import load_session
    from .pipeline import default_frontend, run_session

    sessions_dir = Path(sessions_dir)
    targets = []
    synthetic = sessions_dir / "synthetic-demo"
    if not (synthetic / "calibration.json").exists():
        write_synthetic_session(synthetic, num_frames=120, num_people=4, seed=7)
        yield f"wrote {synthetic}"
    targets.append(synthetic)
    if not synthetic_only:
        p2s = pose2sim_session(sessions_dir / "pose2sim-demo", ensure_pose2sim_demo(cache_dir))
        yield f"prepared {p2s}"
        targets.append(p2s)
    if not run:
        return
    for folder in targets:
        if (folder / "results" / "tracks.json").exists():
            yield f"{folder.name}: results already there"
            continue
        session = load_session(folder)
        yield f"running {folder.name} ({session.num_frames} frames, {len(session.cameras)} views)"
        with ProgressPrinter(folder.name) as progress:
            run_session(
                session,
                folder / "results",
                progress=progress,
                frontend_factory=partial(default_frontend, cache_dir=cache_dir),
            )
        yield f"{folder.name}: done"

"""Sessions made from the real demo material in the shared data folder (../shared/data), for smoke runs and
the overlays that show estimates landing on people: CMU Panoptic's five HD views and the pizza scene."""

from __future__ import annotations

import argparse
import json
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..io.calibration import load_calibration, save_calibration

PANOPTIC_CAMERAS = ("00_03", "00_06", "00_12", "00_13", "00_23")
# The pizza images were warped from 1920x1080: u512 = (u1080 - 960) * s + 480, v512 = (v1080 - 540) * s + 256.
PIZZA_SCALE = 0.474074


def panoptic_demo_session(data_dir: Path, out: Path) -> Path:
    """images/<camera>/<frame>.jpg from panoptic_demo (4 frames, not consecutive) and its Panoptic JSON."""
    src = Path(data_dir) / "panoptic_demo"
    for cam in PANOPTIC_CAMERAS:
        (out / "images" / cam).mkdir(parents=True, exist_ok=True)
        for image in sorted((src / cam).glob("*.jpg")):
            frame = int(image.stem.split("_")[-1])
            dst = out / "images" / cam / f"{frame:08d}.jpg"
            if not dst.exists():
                shutil.copyfile(image, dst)
    cams = load_calibration(src / "camera_parameters.json", cameras=list(PANOPTIC_CAMERAS)).cameras
    save_calibration(out / "calibration.json", cams, format="4d-association")
    (out / "session.json").write_text(json.dumps({"name": "panoptic-demo", "frame_rate": 1.0}) + "\n")
    return out


def pizza_demo_session(data_dir: Path, out: Path) -> Path:
    """The pizza scene's 5 views (960x512, one frame) with the intrinsics moved onto the warped images."""
    src = Path(data_dir) / "pizza_demo"
    cams = []
    s = PIZZA_SCALE
    for cam in load_calibration(src / "calibration.json").cameras:
        K = cam.K.copy()
        K[0, 0] *= s
        K[1, 1] *= s
        K[0, 2] = (K[0, 2] - 960.0) * s + 480.0
        K[1, 2] = (K[1, 2] - 540.0) * s + 256.0
        cams.append(replace(cam, K=K, image_size=(960, 512)))
    for cam in cams:
        (out / "images" / cam.name).mkdir(parents=True, exist_ok=True)
        image = src / "images" / f"view_{cam.name}.jpg"
        shutil.copyfile(image, out / "images" / cam.name / "00000000.jpg")
    save_calibration(out / "calibration.json", cams, format="4d-association")
    (out / "session.json").write_text(json.dumps({"name": "pizza-demo", "frame_rate": 1.0}) + "\n")
    return out


def reprojection_errors(joints: np.ndarray, cameras, peaks_per_view: list[list[np.ndarray]], *, radius: float):
    """Pixel distance from each projected joint to the nearest detected 2D peak of the same joint, per view,
    for joints with a peak within ``radius`` px. ``peaks_per_view[v][j]`` (N, >=2) image pixels."""
    import torch

    from ..camera import project

    out = []
    for v, cam in enumerate(cameras):
        for pose in np.asarray(joints).reshape(-1, 15, 3):
            px, depth = project(cam, torch.from_numpy(pose))
            for j in range(15):
                peaks = peaks_per_view[v][j]
                if len(peaks) == 0 or float(depth[j]) <= 0:
                    continue
                d = np.linalg.norm(peaks[:, :2] - px[j].numpy()[None], axis=1).min()
                if d <= radius:
                    out.append(d)
    return np.asarray(out)


def overlay_report(
    session_dir: Path, out_dir: Path, *, weights: Path | None = None, min_score: float = 0.3, frontend=None
) -> str:
    """Run a real image session frame by frame through the 2D front end and the 3D stage; write one PNG per
    view and frame with the projected skeletons, and report people found and the median reprojection error
    of the projected joints to the 2D heatmap peaks (px, full image). ``frontend``: default ``TfPoseFrontEnd()``."""
    import cv2

    from ..checkpoint import load_weights
    from ..estimate import PoseEstimator, apply_root_rule
    from ..frontend2d.frontend import find_peaks_2d
    from ..frontend2d.tfpose import TfPoseFrontEnd
    from ..io.session import load_session
    from ..io.video import open_frames
    from ..overlay import draw_skeletons
    from ..pipeline import heatmap_peaks

    session = load_session(session_dir)
    jen, arn, _ = load_weights(weights)
    estimator = PoseEstimator(jen, arn)
    frontend = frontend or TfPoseFrontEnd()
    out_dir.mkdir(parents=True, exist_ok=True)
    rig = None
    lines, errors = [], []
    with open_frames(session) as frames:
        for frame, images in frames:
            hm = apply_root_rule(frontend.process(images, session.cameras).heatmaps.clone())
            w, h = hm.shape[-1], hm.shape[-2]
            rig = rig or estimator.rig(session.cameras, session.space, (w, h))
            est = estimator.estimate(rig, hm, views=heatmap_peaks(hm, session.cameras))
            keep = est.poses.scores >= min_score
            joints = est.poses.joints[keep]
            ids = np.arange(1, len(joints) + 1)
            peaks = []
            for v, cam in enumerate(session.cameras):
                W, H = cam.image_size
                per_joint = find_peaks_2d(hm[v].numpy(), threshold=0.3)
                peaks.append([np.c_[(p[:, 0] + 0.5) * W / w - 0.5, (p[:, 1] + 0.5) * H / h - 0.5] for p in per_joint])
                picture = draw_skeletons(images[v], cam, joints, ids)
                cv2.imwrite(str(out_dir / f"frame{frame:04d}_{cam.name}.png"), picture)
            err = reprojection_errors(joints, session.cameras, peaks, radius=0.05 * max(session.cameras[0].image_size))
            errors.append(err)
            lines.append(
                f"frame {frame}: {len(joints)} people (scores {np.round(est.poses.scores[keep], 2).tolist()}), "
                f"median reprojection error {np.median(err) if len(err) else float('nan'):.1f} px "
                f"over {len(err)} joints"
            )
    all_err = np.concatenate(errors) if errors else np.zeros(0)
    lines.append(
        f"{session.name}: median reprojection error {np.median(all_err):.1f} px over {len(all_err)} joint views"
    )
    return "\n".join(lines)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--weights", type=Path, default=None, help="3D model weights (default: the shipped ones)")
    parser.add_argument("--out", type=Path, default=Path("bench-real"), help="where the sessions and PNGs go")


def run(args: argparse.Namespace) -> str:
    """The overlay report of each real demo that ../shared/data holds (none: an empty table)."""
    from ..paths import default_shared

    data = default_shared() / "data"
    reports = []
    for name, make in (("panoptic", panoptic_demo_session), ("pizza", pizza_demo_session)):
        if (data / f"{name}_demo").is_dir():
            folder = make(data, args.out / f"{name}-session")
            reports.append(overlay_report(folder, args.out / f"{name}-overlays", weights=args.weights))
    return "\n".join(reports)

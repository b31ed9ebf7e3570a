"""``voxeltrack eval``: the paper's metrics of a tracks.json against ground truth.

Ground truth is either a tracks.json of true poses (ids = identities; the Panoptic protocol: AP_K, MPJPE,
recall@500, and per-joint MOTA / IDF1 / ID switches), or a Shelf/Campus ``actorsGT.mat`` / ``.npy`` (PCP3D,
actors 1-3, plus the same tracking metrics with the actors as identities).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .metrics import ap_mpjpe, load_actors_gt, paper15_to_shelf14, pcp3d, tracking_scores
from .tracks import Tracks, read_tracks


def _frames(tracks: Tracks, frames: list[int]) -> tuple[list[np.ndarray], list[np.ndarray], list[np.ndarray]]:
    ids, joints, scores = [], [], []
    for f in frames:
        ft = tracks.frame(f)
        ids.append(ft.ids)
        joints.append(ft.joints[:, :15])
        scores.append(ft.scores)
    return ids, joints, scores


def evaluate_tracks(pred: Tracks, gt: Tracks) -> str:
    frames = [int(f) for f in gt.frame_numbers]
    p_ids, p_joints, p_scores = _frames(pred, frames)
    g_ids, g_joints, _ = _frames(gt, frames)
    ap = ap_mpjpe(p_joints, p_scores, g_joints)
    tr = tracking_scores(g_ids, g_joints, p_ids, p_joints)
    aps = "  ".join(f"AP{k} {100 * v:.2f}" for k, v in ap.ap.items())
    return (
        f"{aps}  MPJPE {ap.mpjpe:.2f} mm  recall@500 {100 * ap.recall_500:.2f}\n"
        f"MOTA {100 * tr.mota:.2f}  IDF1 {100 * tr.idf1:.2f}  ID switches {tr.id_switches}  ({len(frames)} frames)"
    )


def evaluate_shelf(pred: Tracks, actors: np.ndarray, *, first_frame: int = 0) -> str:
    """``actors`` (A, T, 14, 3) mm; prediction frame ``first_frame + t`` is ground-truth frame t."""
    A, T = actors.shape[:2]
    p_ids, p_joints, _ = _frames(pred, [first_frame + t for t in range(T)])
    res = pcp3d(actors, p_joints)
    # Tracking with Shelf's 14 joints: predictions converted, actors as identities.
    g_ids, g_joints = [], []
    for t in range(T):
        present = ~np.isnan(actors[:, t]).all(axis=(1, 2))
        g_ids.append(np.flatnonzero(present) + 1)
        g_joints.append(actors[present, t])
    tr = tracking_scores(g_ids, g_joints, p_ids, [paper15_to_shelf14(j) for j in p_joints])
    per_actor = "  ".join(f"actor {a + 1} {v:.1f}" for a, v in enumerate(res.per_actor))
    return (
        f"PCP3D {per_actor}  average(1-3) {res.average:.1f}\n"
        f"MOTA {100 * tr.mota:.2f}  IDF1 {100 * tr.idf1:.2f}  ID switches {tr.id_switches}  ({T} frames)"
    )


def evaluate_files(tracks_path: Path, gt_path: Path, *, protocol: str = "panoptic", first_frame: int = 0) -> str:
    pred = read_tracks(tracks_path)
    if gt_path.suffix in (".mat", ".npy"):
        return evaluate_shelf(pred, load_actors_gt(gt_path), first_frame=first_frame)
    return evaluate_tracks(pred, read_tracks(gt_path))


def voxelpose_fixture_session(fixture_dir: Path, out_dir: Path, *, name: str) -> Path:
    """A session folder from a VoxelPose-style test fixture (``calibration_<name>.json`` and
    ``pred_<name>_maskrcnn_hrnet_coco.pkl``: "{camera}_{frame}" -> [{"pred": 17 x (x, y, score)}]), so that
    real detector output on a real rig runs through ``voxeltrack run`` like any session."""
    import json
    import pickle
    import shutil

    from .io.calibration import load_calibration
    from .io.detections import Detections, FrameDetections, save_detections
    from .skeleton import convert_keypoints

    out_dir.mkdir(parents=True, exist_ok=True)
    calib_src = fixture_dir / f"calibration_{name}.json"
    shutil.copyfile(calib_src, out_dir / "calibration.json")
    cameras = load_calibration(calib_src).cameras
    with open(fixture_dir / f"pred_{name}_maskrcnn_hrnet_coco.pkl", "rb") as fh:
        preds = pickle.load(fh)  # noqa: S301 - a fixture file of the project's own data folder
    (out_dir / "detections").mkdir(exist_ok=True)
    for cam in cameras:
        frames = {}
        for key, people in preds.items():
            c, _, f = str(key).partition("_")
            if c != cam.name:
                continue
            kp = np.array([p["pred"] for p in people], dtype=np.float64).reshape(-1, 17, 3)
            frames[int(f)] = FrameDetections(people=convert_keypoints(kp, "coco17"))
        save_detections(out_dir / "detections" / f"{cam.name}.json", Detections(cam.name, cam.image_size, frames))
    (out_dir / "session.json").write_text(json.dumps({"name": name, "frame_rate": 25.0}) + "\n")
    return out_dir

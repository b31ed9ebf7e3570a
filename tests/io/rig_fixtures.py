"""A small synthetic rig and session folders for the io and rig tests."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from voxeltrack.camera import Camera, look_at

SHARED = Path(__file__).resolve().parents[2] / ".." / "shared" / "data"


def ring_rig(num: int = 4, *, radius: float = 4000.0, height: float = 2500.0, size=(640, 480)) -> list[Camera]:
    """``num`` cameras on a circle (mm, z up) looking at a point 1 m above the origin, slightly distorted."""
    cams = []
    for i in range(num):
        a = 2 * np.pi * i / num + 0.3
        cam = look_at(
            str(i),
            np.array([radius * np.cos(a), radius * np.sin(a), height]),
            np.array([0.0, 0.0, 1000.0]),
            focal=500.0 + 20 * i,
            image_size=size,
        )
        K = cam.K.copy()
        K[0, 2] += 3.0 * i  # principal points off-centre, as in real calibrations
        cams.append(Camera(cam.name, K, cam.R, cam.t, cam.image_size, dist=[-0.1, 0.02, 0.001, -0.001, 0.0]))
    return cams


def write_detections(path: Path, *, layout: str = "coco17", size=(640, 480), frames=None) -> None:
    from voxeltrack.skeleton import LAYOUT_JOINTS

    k = len(LAYOUT_JOINTS.get(layout, LAYOUT_JOINTS["coco17"]))
    if frames is None:
        person = [[100.0 + 5 * j, 200.0 + 3 * j, 0.9] for j in range(k)]
        frames = [{"frame": 0, "people": [{"keypoints": person}]}, {"frame": 2, "people": []}]
    doc = {"format": "voxeltrack.detections/1", "layout": layout, "image_size": list(size), "frames": frames}
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc))

"""A session with real videos, and a 2D front end that reads each frame's number from its pixels.

Each video frame shows its own index in binary (white and black stripes, which survive mp4v coding), so a
front end can tell which frame it was handed; ``GroundTruthFrontEnd`` renders that frame's ground-truth
joints as heatmaps, and appearance maps that depend on the frame number. A dropped or repeated frame at a
chunk boundary then changes the poses, not only the pixels. It is a module of its own so that a cluster's
worker processes can import it (``frontend_factory=partial(GroundTruthFrontEnd, path)``).
"""

from __future__ import annotations

import shutil
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np
import torch

from app.synthetic_session import make_walking_scene, write_session
from voxeltrack.camera import Camera, project
from voxeltrack.frontend2d.frontend import FrontEndOutput, heatmap_size
from voxeltrack.heatmaps import render_keypoints

IMAGE_SIZE = (320, 240)  # (W, H)
_BITS = 8
_STRIPE = IMAGE_SIZE[0] // _BITS


def frame_image(index: int) -> np.ndarray:
    """BGR (H, W, 3): stripe b white when bit b of ``index`` is set."""
    image = np.zeros((IMAGE_SIZE[1], IMAGE_SIZE[0], 3), np.uint8)
    for b in range(_BITS):
        if index >> b & 1:
            image[:, b * _STRIPE : (b + 1) * _STRIPE] = 255
    return image


def frame_index(image: np.ndarray) -> int:
    means = [image[:, b * _STRIPE : (b + 1) * _STRIPE].mean() for b in range(_BITS)]
    return sum(1 << b for b, m in enumerate(means) if m > 127)


def write_video_session(
    folder: Path, *, frames: int, views: int = 3, people: int = 2, seed: int = 0, fps: float = 25.0
) -> Path:
    """SESSION/{calibration.json, session.json, videos/<camera>.mp4 at ``fps``, ground_truth.npy (T, P, 15, 3) mm}."""
    scene = make_walking_scene(views=views, people=people, frames=frames, image_size=IMAGE_SIZE, seed=seed)
    write_session(folder, scene)
    shutil.rmtree(folder / "detections")
    (folder / "videos").mkdir()
    for cam in scene.cameras:
        writer = cv2.VideoWriter(
            str(folder / "videos" / f"{cam.name}.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), fps, IMAGE_SIZE
        )
        assert writer.isOpened()
        for t in range(frames):
            writer.write(frame_image(t))
        writer.release()
    np.save(folder / "ground_truth.npy", scene.joints)
    return folder


class GroundTruthFrontEnd:
    """Heatmaps of the ground-truth joints of the frame whose number the images show."""

    def __init__(self, ground_truth: Path) -> None:
        self.joints = np.load(ground_truth)  # (T, P, 15, 3) world mm

    def process(self, images: Sequence[np.ndarray], cameras: Sequence[Camera]) -> FrontEndOutput:
        indices = {frame_index(image) for image in images}
        assert len(indices) == 1, f"views show different frames: {indices}"
        t = indices.pop()
        size = heatmap_size([c.image_size for c in cameras])
        maps = []
        for cam in cameras:
            pixels, depth = project(cam, torch.from_numpy(self.joints[t]))
            score = (depth > 0).to(torch.float32)[..., None] * 0.9
            keypoints = torch.cat([pixels.to(torch.float32), score], dim=-1)  # (P, 15, 3)
            maps.append(render_keypoints(keypoints, image_size=cam.image_size, heatmap_size=size, sigma=2.0))
        generator = torch.Generator().manual_seed(t)
        features = torch.rand(len(cameras), 8, 6, 8, generator=generator)
        return FrontEndOutput(torch.stack(maps).clamp_(0, 1), features)

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from voxeltrack.camera import look_at, project
from voxeltrack.errors import VoxelTrackError
from voxeltrack.io.video import image_files, open_sources, resize_view
from voxeltrack.paths import default_cache_dir


def _frame(index: int, size=(64, 48)) -> np.ndarray:
    """A frame whose brightness encodes its index (survives lossy video coding)."""
    return np.full((size[1], size[0], 3), 20 * index + 10, np.uint8)


def _video(path: Path, frames: int, fps: float = 25.0) -> Path:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (64, 48))
    assert writer.isOpened()
    for i in range(frames):
        writer.write(_frame(i))
    writer.release()
    return path


def _index(image: np.ndarray) -> int:
    return round((float(image.mean()) - 10) / 20)


def test_frame_i_of_every_video_is_its_ith_decoded_frame_in_any_read_order(tmp_path):
    sources = {"a": _video(tmp_path / "a.mp4", 8), "b": _video(tmp_path / "b.mp4", 8)}
    with open_sources(sources) as frames:
        assert frames.names == ("a", "b") and len(frames) == 8 and frames.frame_rate == pytest.approx(25.0)
        assert [[_index(im) for im in images] for _, images in frames] == [[i, i] for i in range(8)]
        assert [_index(frames.read(i)[1]) for i in (6, 2, 3, 7, 0)] == [6, 2, 3, 7, 0]  # seeks


def test_views_of_unequal_length_are_cut_to_the_shortest(tmp_path):
    sources = {"a": _video(tmp_path / "a.mp4", 8), "b": _video(tmp_path / "b.mp4", 5)}
    with open_sources(sources) as frames:
        assert len(frames) == 5
        assert [_index(images[0]) for _, images in frames] == [0, 1, 2, 3, 4]


def test_videos_of_different_frame_rates_are_refused_naming_the_file(tmp_path):
    sources = {"a": _video(tmp_path / "a.mp4", 4, fps=25.0), "b": _video(tmp_path / "b.mp4", 4, fps=30.0)}
    with pytest.raises(VoxelTrackError, match=r"b\.mp4: frame rate 30 fps differs from a\.mp4's 25 fps"):
        open_sources(sources)


def test_a_file_that_is_not_a_video_is_refused_naming_it(tmp_path):
    bad = tmp_path / "cam.mp4"
    bad.write_bytes(b"not a video")
    with pytest.raises(VoxelTrackError, match="cam.mp4: cannot open this video"):
        open_sources({"cam": bad})


def test_image_folders_are_read_in_frame_number_order(tmp_path):
    folder = tmp_path / "cam0"
    folder.mkdir()
    for i in (10, 2, 1):
        cv2.imwrite(str(folder / f"frame_{i}.png"), _frame(i % 8))
    assert [p.name for p in image_files(folder)] == ["frame_1.png", "frame_2.png", "frame_10.png"]
    other = [tmp_path / f"x{i}.png" for i in range(3)]
    for i, p in enumerate(other):
        cv2.imwrite(str(p), _frame(i))
    with open_sources({"cam0": folder, "cam1": other}) as frames:
        assert [[_index(im) for im in images] for _, images in frames] == [[1, 0], [2, 1], [2, 2]]


def test_an_image_of_another_size_mid_sequence_is_refused_naming_it(tmp_path):
    files = [tmp_path / "f0.png", tmp_path / "f1.png"]
    cv2.imwrite(str(files[0]), _frame(0))
    cv2.imwrite(str(files[1]), _frame(1, size=(32, 24)))
    with (
        open_sources({"cam": files}) as frames,
        pytest.raises(VoxelTrackError, match="f1.png: frame 1 is 32x24"),
    ):
        frames.read(1)


def test_resize_view_keeps_projection_consistent_with_the_pixel_convention():
    camera = look_at("c", np.array([3000.0, -2000.0, 1500.0]), np.zeros(3), focal=1100.0, image_size=(1920, 1080))
    image = np.zeros((1080, 1920, 3), np.uint8)
    small, small_camera = resize_view(image, camera, (480, 270))
    assert small.shape == (270, 480, 3) and small_camera.image_size == (480, 270)
    points = torch.tensor([[0.0, 0.0, 900.0], [400.0, -300.0, 1700.0]], dtype=torch.float64)
    full_px, _ = project(camera, points)
    small_px, _ = project(small_camera, points)
    torch.testing.assert_close(small_px, (full_px + 0.5) * 0.25 - 0.5)


def test_pose2sim_demo_videos_decode_as_four_synchronised_portrait_views():
    demo = default_cache_dir() / "demos" / "pose2sim_multiperson"
    if not (demo / "videos" / "cam04.mp4").is_file():
        pytest.skip("Pose2Sim demo not fetched (voxeltrack.frontend2d.ensure_pose2sim_demo)")
    with open_sources({f"cam0{i}": demo / "videos" / f"cam0{i}.mp4" for i in range(1, 5)}) as frames:
        assert len(frames) == 100 and frames.frame_rate == pytest.approx(60.0)
        images = frames.read(99)
        assert all(im.shape == (1920, 1088, 3) and im.dtype == np.uint8 for im in images)
        assert all(float(im.std()) > 5 for im in images)  # real pictures, not blank frames

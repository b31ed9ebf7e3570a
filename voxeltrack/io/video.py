"""Frames of every view: videos (one per camera) and image folders (one sorted folder per camera).

Alignment rule, one for the whole project: frame i of the session is the i-th decoded frame of every video
and the i-th file of every image folder (sorted by the last number in the name, as ``io.session`` sorts
them). Views of unequal length are cut to the shortest (``load_session`` warns). Videos whose frame rates
differ are refused (``VoxelTrackError`` naming the video): index alignment would silently pair frames taken
at different times. Frames are BGR uint8 (H, W, 3), as OpenCV decodes them.

Resizing a view changes its pixels, so its camera changes with it: ``resize_view`` returns both, the camera
from ``Camera.scaled`` (the pixel-centre convention kept).
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING

import cv2
import numpy as np

from ..camera import Camera
from ..errors import VoxelTrackError

if TYPE_CHECKING:
    from .session import Session

FRAME_RATE_TOLERANCE = 1e-3  # relative; 59.94 vs 60 fps is already a different clock


class VideoReader:
    """Frames of one video by index; sequential reads decode in order, others seek first."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._cap = cv2.VideoCapture(str(self.path))
        if not self._cap.isOpened():
            raise VoxelTrackError(self.path, "cannot open this video (unknown codec or not a video)")
        self.size = (
            int(self._cap.get(cv2.CAP_PROP_FRAME_WIDTH)),
            int(self._cap.get(cv2.CAP_PROP_FRAME_HEIGHT)),
        )
        self.num_frames = int(self._cap.get(cv2.CAP_PROP_FRAME_COUNT))
        self.frame_rate = float(self._cap.get(cv2.CAP_PROP_FPS))
        self._next = 0  # index of the frame the next cap.read() returns

    def read(self, index: int) -> np.ndarray:
        if not 0 <= index < self.num_frames:
            raise IndexError(f"{self.path}: frame {index} out of range 0..{self.num_frames - 1}")
        # Chunks of a run start anywhere (``chunks.py``): a seek that lands elsewhere would shift frames.
        if index != self._next and not self._seek(index):
            self._next = -1
            raise VoxelTrackError(self.path, f"cannot seek to frame {index} exactly; re-encode the video")
        ok, frame = self._cap.read()
        if not ok or frame is None:
            self._next = -1  # position unknown: seek next time
            raise VoxelTrackError(self.path, f"cannot decode frame {index} (the video reports {self.num_frames})")
        self._next = index + 1
        return frame

    def _seek(self, index: int) -> bool:
        return bool(self._cap.set(cv2.CAP_PROP_POS_FRAMES, index)) and self._cap.get(cv2.CAP_PROP_POS_FRAMES) == index

    def close(self) -> None:
        self._cap.release()


class ImageFolderReader:
    """Frames of one camera from image files, in the given (already sorted) order."""

    def __init__(self, files: Sequence[str | Path]) -> None:
        self.files = [Path(f) for f in files]
        if not self.files:
            raise ValueError("an image folder reader needs at least one file")
        self.path = self.files[0].parent
        self.num_frames = len(self.files)
        self.frame_rate = 0.0  # unknown: image folders carry no clock
        first = self.read(0)
        self.size = (first.shape[1], first.shape[0])

    def read(self, index: int) -> np.ndarray:
        path = self.files[index]
        image = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if image is None:
            raise VoxelTrackError(path, "cannot read this image")
        return image

    def close(self) -> None:
        pass


class MultiViewFrames:
    """Synchronised frames of several cameras: ``read(i)`` gives one BGR image per view, in ``names`` order.

    Iterating yields ``(i, images)`` for i in 0..num_frames-1. A context manager: ``close`` releases videos.
    """

    def __init__(self, readers: Mapping[str, VideoReader | ImageFolderReader], *, num_frames: int | None = None):
        self.readers = dict(readers)
        self.names = tuple(self.readers)
        rates = [(r.frame_rate, r.path) for r in self.readers.values() if isinstance(r, VideoReader)]
        for rate, path in rates[1:]:
            if abs(rate - rates[0][0]) > FRAME_RATE_TOLERANCE * max(rate, rates[0][0]):
                raise VoxelTrackError(
                    path,
                    f"frame rate {rate:g} fps differs from {rates[0][1].name}'s {rates[0][0]:g} fps; "
                    "re-encode the views to one rate",
                )
        self.frame_rate = rates[0][0] if rates else 0.0
        shortest = min(r.num_frames for r in self.readers.values())
        self.num_frames = shortest if num_frames is None else min(num_frames, shortest)

    def read(self, index: int) -> list[np.ndarray]:
        images = []
        for reader in self.readers.values():
            image = reader.read(index)
            if (image.shape[1], image.shape[0]) != reader.size:
                where = reader.files[index] if isinstance(reader, ImageFolderReader) else reader.path
                raise VoxelTrackError(
                    where,
                    f"frame {index} is {image.shape[1]}x{image.shape[0]} but the view's frames are "
                    f"{reader.size[0]}x{reader.size[1]}",
                )
            images.append(image)
        return images

    def __iter__(self) -> Iterator[tuple[int, list[np.ndarray]]]:
        for index in range(self.num_frames):
            yield index, self.read(index)

    def __len__(self) -> int:
        return self.num_frames

    def close(self) -> None:
        for reader in self.readers.values():
            reader.close()

    def __enter__(self) -> MultiViewFrames:
        return self

    def __exit__(self, kind: type[BaseException] | None, value: BaseException | None, tb: TracebackType | None) -> None:
        self.close()


def open_frames(session: Session) -> MultiViewFrames:
    """The session's videos / image folders, one per camera in ``session.cameras`` order."""
    readers: dict[str, VideoReader | ImageFolderReader] = {}
    try:
        for camera in session.cameras:
            if camera.name in session.videos:
                readers[camera.name] = VideoReader(session.videos[camera.name])
            elif camera.name in session.images:
                readers[camera.name] = ImageFolderReader(session.images[camera.name])
            else:
                raise VoxelTrackError(session.root, f"camera {camera.name!r} has neither a video nor images")
        return MultiViewFrames(readers, num_frames=session.num_frames)
    except BaseException:
        for reader in readers.values():
            reader.close()
        raise


def open_sources(sources: Mapping[str, str | Path | Sequence[str | Path]]) -> MultiViewFrames:
    """Frames from explicit sources: camera name -> a video file, an image folder or a list of image files."""
    readers: dict[str, VideoReader | ImageFolderReader] = {}
    try:
        for name, source in sources.items():
            if isinstance(source, str | Path) and Path(source).is_dir():
                readers[name] = ImageFolderReader(image_files(source))
            elif isinstance(source, str | Path):
                readers[name] = VideoReader(source)
            else:
                readers[name] = ImageFolderReader(list(source))
        return MultiViewFrames(readers)
    except BaseException:
        for reader in readers.values():
            reader.close()
        raise


def image_files(folder: str | Path) -> list[Path]:
    """The image files of a folder in frame order (by the last number in the name, as ``io.session``)."""
    from .session import IMAGE_SUFFIXES, _frame_key

    folder = Path(folder)
    files = sorted((p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES), key=_frame_key)
    if not files:
        raise VoxelTrackError(folder, f"holds no images ({', '.join(IMAGE_SUFFIXES)})")
    return files


def resize_view(image: np.ndarray, camera: Camera, size: tuple[int, int]) -> tuple[np.ndarray, Camera]:
    """The image resized to ``size`` (W, H) and the camera that goes with it (``Camera.scaled``).

    Shrinking uses area averaging (no aliasing), enlarging bilinear interpolation.
    """
    if (image.shape[1], image.shape[0]) != camera.image_size:
        raise ValueError(
            f"camera {camera.name}: image is {image.shape[1]}x{image.shape[0]}, calibration "
            f"{camera.image_size[0]}x{camera.image_size[1]}"
        )
    shrink = size[0] * size[1] < image.shape[0] * image.shape[1]
    resized = cv2.resize(image, tuple(size), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)
    return resized, camera.scaled(size)

"""The session's own pictures of a frame (from images/ or videos/), downscaled, for the view strip and the
camera frustums of the 3D scene.

Frame ``f`` is the f-th image of ``images/<camera>/`` (in frame-number order) or the f-th frame of
``videos/<camera>.<ext>``, as the session loader counts them. Videos are kept open (one capture per camera)
and read on forward when frames are asked for in order, which is what playing does; a jump seeks.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from pathlib import Path

import cv2
import numpy as np

from .errors import NotFound
from .workspace import Workspace

_CACHE_ITEMS = 64


class _Video:
    def __init__(self, path: Path) -> None:
        self.capture = cv2.VideoCapture(str(path))
        self.next_frame = 0
        self.lock = threading.Lock()

    def read(self, frame: int) -> np.ndarray | None:
        with self.lock:
            if frame != self.next_frame:
                self.capture.set(cv2.CAP_PROP_POS_FRAMES, frame)
            ok, image = self.capture.read()
            self.next_frame = frame + 1 if ok else -1
            return image if ok else None


class FrameImages:
    """Reads, downscales and caches frame pictures of the sessions of a workspace."""

    def __init__(self, workspace: Workspace) -> None:
        self.workspace = workspace
        self._lock = threading.Lock()
        self._videos: dict[tuple[str, str], _Video] = {}
        self._cache: OrderedDict[tuple, np.ndarray] = OrderedDict()

    def available(self, name: str) -> bool:
        try:
            session = self.workspace.session(name)
        except (ValueError, NotFound):
            return False
        return bool(session.images or session.videos)

    def image(self, name: str, camera: str, frame: int, *, width: int) -> np.ndarray:
        """The frame's picture of ``camera`` as BGR uint8 (h, width, 3); NotFound when the view has none."""
        key = (name, camera, frame, width)
        with self._lock:
            hit = self._cache.get(key)
            if hit is not None:
                self._cache.move_to_end(key)
                return hit
        full = self._read(name, camera, frame)
        h, w = full.shape[:2]
        width = max(16, min(int(width), w))
        small = cv2.resize(full, (width, max(1, round(h * width / w))), interpolation=cv2.INTER_AREA)
        with self._lock:
            self._cache[key] = small
            while len(self._cache) > _CACHE_ITEMS:
                self._cache.popitem(last=False)
        return small

    def jpeg(self, name: str, camera: str, frame: int, *, width: int, quality: int = 80) -> bytes:
        ok, data = cv2.imencode(
            ".jpg", self.image(name, camera, frame, width=width), [cv2.IMWRITE_JPEG_QUALITY, quality]
        )
        if not ok:
            raise NotFound(f"cannot encode the picture of {camera!r} at frame {frame}")
        return data.tobytes()

    def _read(self, name: str, camera: str, frame: int) -> np.ndarray:
        session = self.workspace.session(name)
        if not 0 <= frame < session.num_frames:
            # A video seeks to its nearest frame (frame 0 for -1), so the range is checked here, not by it.
            raise NotFound(f"session {name!r} has no frame {frame} (frames 0 to {session.num_frames - 1})")
        files = session.images.get(camera)
        if files:
            if not 0 <= frame < len(files):
                raise NotFound(f"camera {camera!r} has no image for frame {frame}")
            image = cv2.imread(str(files[frame]), cv2.IMREAD_COLOR)
            if image is None:
                raise NotFound(f"{files[frame].name}: cannot read the image")
            return image
        video = session.videos.get(camera)
        if video is None:
            raise NotFound(f"camera {camera!r} of session {name!r} has no images or video")
        with self._lock:
            reader = self._videos.get((name, camera))
            if reader is None:
                reader = self._videos[(name, camera)] = _Video(video)
        image = reader.read(frame)
        if image is None:
            raise NotFound(f"{video.name}: no frame {frame}")
        return image

    def forget(self, name: str) -> None:
        """Close the videos of session ``name`` (it was deleted or replaced)."""
        with self._lock:
            for key in [k for k in self._videos if k[0] == name]:
                self._videos.pop(key).capture.release()
            for key in [k for k in self._cache if k[0] == name]:
                del self._cache[key]

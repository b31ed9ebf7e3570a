"""A session folder (the interchange contract): calibration, per-camera sources, optional session.json.

::

    SESSION/
      session.json          optional: name, frame_rate, first_frame, space {center, size} (mm; center in
                            world coordinates, size along the space's floor x, y and up axes)
      calibration.json      any JSON calibration format; without it: intri.yml + extri.yml, one *.toml or one
                            *.qca.txt (in SESSION/ or SESSION/calibration/)
      videos/<camera>.<ext>
      images/<camera>/<frame files>
      detections/<camera>.json   native detections or COCO keypoint results;
      detections/<camera>/       or a folder of OpenPose *_keypoints.json

``load_session`` checks all of it up front, so that a bad upload fails at once with a one-line reason.
"""

from __future__ import annotations

import json
import re
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from ..camera import Camera
from ..coverage import VOXEL_MM, check_rig, fit_space, space_rotation
from ..errors import VoxelTrackError
from ..volume import Space
from .calibration import Calibration, load_calibration, up_vector
from .detections import Detections, load_coco_results, load_detections, load_openpose_folder

VIDEO_SUFFIXES = (".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v", ".mpg", ".mpeg")
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp")
DEFAULT_FRAME_RATE = 25.0  # Shelf's and Campus's rate; used only when neither session.json nor a video says
ACCEPTED_CALIBRATIONS = (
    "calibration.json (VoxelPose, CMU Panoptic or 4D-association JSON), intri.yml + extri.yml "
    "(OpenCV/EasyMocap), one *.toml (anipose/Pose2Sim) or one *.qca.txt (Qualisys)"
)
_SESSION_KEYS = ("name", "frame_rate", "first_frame", "space")


@dataclass(frozen=True)
class Session:
    """A loaded session. ``cameras`` are the calibration's cameras that have a source, in calibration order,
    with the image size of their source; world mm (see ``io.calibration``)."""

    root: Path
    name: str
    cameras: tuple[Camera, ...]
    space: Space
    space_source: str  # "session.json" | "fitted"
    frame_rate: float
    first_frame: int
    num_frames: int
    detections: dict[str, Detections] | None
    videos: dict[str, Path]
    images: dict[str, list[Path]]
    calibration: Calibration
    space_report: str = ""
    warnings: tuple[str, ...] = field(default=())

    @property
    def camera_names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.cameras)


def write_session_json(
    folder: str | Path,
    *,
    name: str | None = None,
    frame_rate: float | None = None,
    first_frame: int | None = None,
    space: tuple[Any, Any] | None = None,
) -> Path:
    """Write FOLDER/session.json (the contract's optional fields; the ones given), atomically; returns its path.
    ``space``: (centre (3,), size (3,)) in mm, world axes."""
    from .atomic import atomic_file

    meta: dict[str, Any] = {}
    if name is not None:
        meta["name"] = name
    if frame_rate is not None:
        meta["frame_rate"] = float(frame_rate)
    if first_frame is not None:
        meta["first_frame"] = int(first_frame)
    if space is not None:
        center, size = (np.asarray(a, dtype=np.float64).reshape(3).tolist() for a in space)
        meta["space"] = {"center": center, "size": size}
    path = Path(folder) / "session.json"
    with atomic_file(path, "w") as f:
        f.write(json.dumps(meta, indent=1) + "\n")
    return path


def load_session(path: str | Path, *, voxel_mm: float = VOXEL_MM) -> Session:
    """Read and check a session folder; raises ``VoxelTrackError`` naming the file at fault."""
    root = Path(path)
    if not root.is_dir():
        raise VoxelTrackError(root, "not a session folder (no such directory)")
    warnings: list[str] = []
    meta = _read_session_json(root / "session.json", warnings)
    calib_path = find_calibration(root)
    if calib_path is None:
        nested = [d for d in _visible_entries(root) if d.is_dir() and find_calibration(d) is not None]
        # An archive that unpacks to one folder holding the session is the usual upload mistake: say so.
        hint = f" (but {nested[0].name}/ has one: is that the session folder?)" if len(nested) == 1 else ""
        raise VoxelTrackError(root, f"empty session: no calibration{hint}; expected {ACCEPTED_CALIBRATIONS}")
    calibration = load_calibration(calib_path)

    videos = _videos(root / "videos")
    images = _images(root / "images")
    det_paths = _detection_paths(root / "detections")
    named = {**{n: p for n, p in videos.items()}, **{n: root / "images" / n for n in images}, **det_paths}
    if not named:
        raise VoxelTrackError(root, "empty session: no videos/, images/ or detections/ for any camera")
    calibration = _with_cameras(calib_path, calibration, list(named))
    known = set(calibration.names)
    for name, where in sorted(named.items()):
        if name not in known:
            raise VoxelTrackError(
                where,
                f"camera {name!r} is not in the calibration (its cameras: {', '.join(calibration.names)})",
            )

    # Image sizes from the sources; they override the calibration's (which may be a guess).
    sizes: dict[str, tuple[tuple[int, int], Path]] = {}
    video_frames: dict[str, int] = {}
    fps: list[float] = []
    for name, video in videos.items():
        size, count, rate = _probe_video(video)
        sizes[name] = (size, video)
        video_frames[name] = count
        if rate > 0:
            fps.append(rate)
    for name, files in images.items():
        size = _probe_image(files[0])
        _agree(sizes, name, size, files[0])
    detections: dict[str, Detections] = {}
    for name, det_path in det_paths.items():
        size_hint = sizes.get(name, (calibration.camera(name).image_size, calib_path))[0]
        detections[name] = _load_detections(det_path, name, size_hint)
        _agree(sizes, name, detections[name].image_size, det_path)

    cameras = []
    for cam in calibration.cameras:
        if cam.name not in named:
            continue
        size, source = sizes.get(cam.name, (cam.image_size, calib_path))
        cameras.append(_fit_image_size(calib_path, cam, size, source, cam.name in calibration.inferred_image_size))
    if len(cameras) < 2:
        have = ", ".join(c.name for c in cameras) or "none"
        raise VoxelTrackError(
            root,
            f"need at least 2 cameras with a source, have {len(cameras)} ({have}); calibration cameras: "
            f"{', '.join(calibration.names)}",
        )

    num_frames = _num_frames(videos, video_frames, images, detections, warnings)
    frame_rate = float(meta.get("frame_rate", fps[0] if fps else DEFAULT_FRAME_RATE))
    if "space" in meta:
        center, size = meta["space"]
        R = space_rotation(up_vector(calibration.up_axis))
        space = Space.with_voxel_size(center, size, voxel_mm, R_world_space=R)
        space_source, report = "session.json", f"capture space from session.json, up {calibration.up_axis}"
    else:
        try:
            space, report = fit_space(cameras, up=calibration.up_axis, voxel_mm=voxel_mm)
        except ValueError as e:
            raise VoxelTrackError(calib_path, f"cannot fit a capture space: {e}") from None
        space_source = "fitted"
    warnings += check_rig(cameras, space, detections)
    return Session(
        root=root,
        name=str(meta.get("name", root.name)),
        cameras=tuple(cameras),
        space=space,
        space_source=space_source,
        frame_rate=frame_rate,
        first_frame=int(meta.get("first_frame", 0)),
        num_frames=num_frames,
        detections=detections or None,
        videos={n: p for n, p in videos.items() if n in known},
        images={n: f for n, f in images.items() if n in known},
        calibration=calibration,
        space_report=report,
        warnings=tuple(warnings),
    )


def find_calibration(root: Path) -> Path | None:
    """The session's calibration file, by the order of ``ACCEPTED_CALIBRATIONS``; None when there is none."""
    for folder in (root, root / "calibration"):
        if not folder.is_dir():
            continue
        if (folder / "calibration.json").is_file():
            return folder / "calibration.json"
        if any((folder / f"intri{e}").is_file() for e in (".yml", ".yaml")):
            return folder
        for pattern in ("*.toml", "*.qca.txt"):
            found = sorted(p for p in folder.glob(pattern) if p.is_file())
            if len(found) > 1:
                raise VoxelTrackError(
                    folder,
                    f"{len(found)} {pattern} calibrations ({', '.join(p.name for p in found)}); keep one",
                )
            if found:
                return found[0]
    return None


# --- session.json -------------------------------------------------------------------------------------------


def _read_session_json(path: Path, warnings: list[str]) -> dict[str, Any]:
    if not path.exists():
        return {}
    try:
        data = json.loads(path.read_text(encoding="utf-8-sig"))
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        where = f" at line {e.lineno} column {e.colno}: {e.msg}" if isinstance(e, json.JSONDecodeError) else ""
        raise VoxelTrackError(path, f"malformed JSON{where}") from None
    if not isinstance(data, Mapping):
        raise VoxelTrackError(path, "must be a JSON object {name, frame_rate, first_frame, space}")
    out: dict[str, Any] = {}
    unknown = [k for k in data if k not in _SESSION_KEYS]
    if unknown:
        warnings.append(
            f"session.json: ignored unknown fields {', '.join(unknown)} (known: {', '.join(_SESSION_KEYS)})"
        )
    if "name" in data:
        if not isinstance(data["name"], str):
            raise VoxelTrackError(path, "'name' must be a string")
        out["name"] = data["name"]
    if "frame_rate" in data:
        rate = data["frame_rate"]
        if isinstance(rate, bool) or not isinstance(rate, int | float) or not rate > 0:
            raise VoxelTrackError(path, f"'frame_rate' must be a positive number, got {rate!r}")
        out["frame_rate"] = float(rate)
    if "first_frame" in data:
        first = data["first_frame"]
        if isinstance(first, bool) or not isinstance(first, int) or first < 0:
            raise VoxelTrackError(path, f"'first_frame' must be an integer >= 0, got {first!r}")
        out["first_frame"] = first
    if "space" in data:
        space = data["space"]
        if not isinstance(space, Mapping) or "center" not in space or "size" not in space:
            raise VoxelTrackError(path, '\'space\' must be {"center": [x, y, z], "size": [sx, sy, sz]} in mm')
        vectors = []
        for key in ("center", "size"):
            try:
                v = np.asarray(space[key], dtype=np.float64).reshape(-1)
            except (TypeError, ValueError):
                v = np.zeros(0)
            if v.size != 3 or not np.all(np.isfinite(v)):
                raise VoxelTrackError(path, f"space.{key} must be three numbers (mm), got {space[key]!r}")
            vectors.append(v)
        if np.any(vectors[1] <= 0):
            raise VoxelTrackError(path, f"space.size must be positive (mm), got {space['size']!r}")
        out["space"] = tuple(vectors)
    return out


# --- sources ------------------------------------------------------------------------------------------------


def _visible_entries(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if not p.name.startswith("."))


def _videos(folder: Path) -> dict[str, Path]:
    if not folder.is_dir():
        return {}
    out: dict[str, Path] = {}
    for p in _visible_entries(folder):
        if p.is_file() and p.suffix.lower() in VIDEO_SUFFIXES:
            if p.stem in out:
                raise VoxelTrackError(p, f"two videos for camera {p.stem!r} ({out[p.stem].name}, {p.name}); keep one")
            out[p.stem] = p
    return out


def _frame_key(p: Path) -> tuple[int, str]:
    numbers = re.findall(r"\d+", p.stem)
    return (int(numbers[-1]) if numbers else -1, p.name)


def _images(folder: Path) -> dict[str, list[Path]]:
    if not folder.is_dir():
        return {}
    out: dict[str, list[Path]] = {}
    for d in _visible_entries(folder):
        if not d.is_dir():
            continue
        files = sorted((p for p in d.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES), key=_frame_key)
        if not files:
            raise VoxelTrackError(d, f"holds no images ({', '.join(IMAGE_SUFFIXES)})")
        out[d.name] = files
    return out


def _detection_paths(folder: Path) -> dict[str, Path]:
    if not folder.is_dir():
        return {}
    out: dict[str, Path] = {}
    for p in _visible_entries(folder):
        if p.is_file() and p.suffix.lower() == ".json":
            out[p.stem] = p
        elif p.is_dir() and any(p.glob("*_keypoints.json")):
            out[p.name] = p
    return out


def _load_detections(path: Path, camera: str, image_size: tuple[int, int]) -> Detections:
    if path.is_dir():
        return load_openpose_folder(path, image_size=image_size, camera=camera)
    if path.read_bytes()[:64].lstrip().startswith(b"["):
        return load_coco_results(path, image_size=image_size, camera=camera)
    return load_detections(path, camera=camera)


def _probe_video(path: Path) -> tuple[tuple[int, int], int, float]:
    cap = cv2.VideoCapture(str(path))
    try:
        if not cap.isOpened():
            raise VoxelTrackError(path, "cannot open this video (unknown codec or not a video)")
        w, h = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        rate = float(cap.get(cv2.CAP_PROP_FPS))
    finally:
        cap.release()
    if w <= 0 or h <= 0 or count <= 0:
        raise VoxelTrackError(path, f"video reports {w}x{h} pixels and {count} frames: unreadable")
    return (w, h), count, rate


def _probe_image(path: Path) -> tuple[int, int]:
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise VoxelTrackError(path, "cannot read this image")
    return int(image.shape[1]), int(image.shape[0])


def _agree(sizes: dict[str, tuple[tuple[int, int], Path]], name: str, size: tuple[int, int], source: Path) -> None:
    if name in sizes and sizes[name][0] != size:
        other_size, other = sizes[name]
        raise VoxelTrackError(
            source,
            f"is {size[0]}x{size[1]} but {other.name} of camera {name!r} is {other_size[0]}x{other_size[1]}",
        )
    sizes.setdefault(name, (size, source))


def _with_cameras(path: Path, calibration: Calibration, names: list[str]) -> Calibration:
    """Panoptic's default is its HD cameras; a session that names VGA or Kinect cameras gets those as well."""
    missing = [n for n in names if n not in calibration.names]
    if not missing or calibration.format != "panoptic":
        return calibration
    try:
        return load_calibration(path, cameras=[*calibration.names, *missing])
    except VoxelTrackError:
        return calibration  # the caller names the first camera the calibration lacks


def _fit_image_size(path: Path, cam: Camera, size: tuple[int, int], source: Path, inferred: bool) -> Camera:
    """The camera for images of ``size``: the same intrinsics, rescaled ones, or an error if neither fits."""
    if cam.image_size == size:
        return cam
    sx, sy = size[0] / cam.image_size[0], size[1] / cam.image_size[1]
    if abs(sx - sy) <= 0.01 * max(sx, sy):
        return cam.scaled(size)  # the same view resized (a downscaled video, a binned sensor)
    cx, cy = cam.K[0, 2], cam.K[1, 2]
    if inferred and 0.3 * size[0] < cx < 0.7 * size[0] and 0.3 * size[1] < cy < 0.7 * size[1]:
        return replace(cam, image_size=size)  # the calibration's size was only a guess from its principal point
    said = "guessed from its principal point" if inferred else "given by the calibration"
    raise VoxelTrackError(
        source,
        f"is {size[0]}x{size[1]}, but camera {cam.name!r}'s intrinsics (principal point {cx:.0f}, {cy:.0f}) "
        f"belong to {cam.image_size[0]}x{cam.image_size[1]} images ({said}), not a plain rescale; "
        f"fix the calibration ({path.name}) for these images",
    )


def _num_frames(
    videos: dict[str, Path],
    video_frames: dict[str, int],
    images: dict[str, list[Path]],
    detections: dict[str, Detections],
    warnings: list[str],
) -> int:
    lengths = {**{n: len(f) for n, f in images.items()}, **video_frames}  # a video's count wins over images
    if lengths:
        shortest = min(lengths.values())
        if max(lengths.values()) != shortest:
            listed = ", ".join(f"{n}: {k}" for n, k in sorted(lengths.items()))
            warnings.append(f"views have unequal lengths ({listed}); using the shortest, {shortest} frames")
        for name, det in detections.items():
            if det.num_frames > shortest:
                warnings.append(
                    f"detections/{name}: frames up to {det.num_frames - 1} but the session has {shortest}; "
                    "later frames are ignored"
                )
        return shortest
    # Detections only: a frame without an entry has no detections, so the longest file tells the length.
    return max((d.num_frames for d in detections.values()), default=0)

"""2D detections of one camera, read from the project's own file, OpenPose JSON folders or COCO results.

Whatever the source, joints come out in the paper's 15-joint order (``skeleton.JOINTS``), in pixels of the
full image (origin at the top-left pixel's centre), with a score in [0, 1] where 0 means "not detected".

The native file (``detections/<camera>.json``, the interchange contract) is::

    {"format": "voxeltrack.detections/1", "layout": "body25", "image_size": [W, H],
     "frames": [{"frame": 0, "candidates": [[[x, y, score], ...], ...]},
                {"frame": 1, "people": [{"keypoints": [[x, y, score], ...]}]}]}
"""

from __future__ import annotations

import json
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import VoxelTrackError
from ..skeleton import LAYOUT_JOINTS, LAYOUTS, NUM_JOINTS, convert_candidates, convert_keypoints
from .atomic import write_text

FORMAT = "voxeltrack.detections/1"
# A detector may place a joint of a person cut by the image border a little outside it; beyond this fraction
# of the image's size a point is a sign of wrong units or a wrong image_size.
_OUTSIDE_MARGIN = 0.25
_OPENPOSE_LAYOUTS = {75: "body25", 54: "coco18"}  # length of pose_keypoints_2d -> layout


def _empty_candidates() -> list[np.ndarray]:
    return [np.zeros((0, 3)) for _ in range(NUM_JOINTS)]


@dataclass(frozen=True)
class FrameDetections:
    """One camera's detections in one frame, in the paper's 15 joints, pixels.

    ``people`` (P, 15, 3): grouped keypoints (x, y, score), one row per detected person.
    ``candidates``: 15 arrays (N_j, 3), ungrouped peaks per joint as a bottom-up detector gives them.
    """

    people: np.ndarray = field(default_factory=lambda: np.zeros((0, NUM_JOINTS, 3)))  # (P, 15, 3)
    candidates: list[np.ndarray] = field(default_factory=_empty_candidates)  # 15 x (N, 3)

    def joint_peaks(self) -> list[np.ndarray]:
        """All detected points per joint, 15 x (N, 3): candidates and the people's keypoints scored > 0."""
        peaks = []
        for j in range(NUM_JOINTS):
            from_people = self.people[:, j, :]
            peaks.append(np.concatenate([self.candidates[j], from_people[from_people[:, 2] > 0]], axis=0))
        return peaks


def ungrouped(view: FrameDetections) -> FrameDetections:
    """The same detections without their grouping into people (the paper's bottom-up input): every detected
    keypoint (score > 0) of every person becomes a candidate of its joint, beside the existing candidates."""
    return FrameDetections(people=np.zeros((0, NUM_JOINTS, 3)), candidates=view.joint_peaks())


@dataclass(frozen=True)
class Detections:
    """All detections of one camera. ``image_size`` (W, H) in pixels; ``frames`` maps a frame number (from 0
    within the session) to its detections; frames without an entry have none."""

    camera: str
    image_size: tuple[int, int]  # (W, H)
    frames: dict[int, FrameDetections]

    @property
    def num_frames(self) -> int:
        """Last frame with an entry + 1 (0 when empty)."""
        return max(self.frames) + 1 if self.frames else 0


# --- native format ------------------------------------------------------------------------------------------


def load_detections(path: str | Path, *, camera: str | None = None) -> Detections:
    """Read a native ``voxeltrack.detections/1`` file (the camera's name defaults to the file's stem)."""
    path = Path(path)
    data = _read_json(path)
    if not isinstance(data, Mapping):
        raise VoxelTrackError(path, f'expected a JSON object with "format": "{FORMAT}"')
    if "format" not in data:
        raise VoxelTrackError(path, f"missing field 'format' (expected \"{FORMAT}\")")
    if data["format"] != FORMAT:
        raise VoxelTrackError(path, f'format is {data["format"]!r}, this version reads "{FORMAT}"')
    layout = _layout(path, _require(path, data, "layout"))
    size = _image_size(path, _require(path, data, "image_size"))
    frames_raw = _require(path, data, "frames")
    if not isinstance(frames_raw, list):
        raise VoxelTrackError(path, "'frames' must be a list")
    expected = len(LAYOUT_JOINTS[layout])
    frames: dict[int, FrameDetections] = {}
    raw: dict[int, np.ndarray] = {}  # frame -> (N, 3) every point as the file gives it, for the range check
    for i, entry in enumerate(frames_raw):
        if not isinstance(entry, Mapping) or "frame" not in entry:
            raise VoxelTrackError(path, f"frames[{i}]: missing field 'frame'")
        frame = entry["frame"]
        if isinstance(frame, bool) or not isinstance(frame, int) or frame < 0:
            raise VoxelTrackError(path, f"frames[{i}]: 'frame' must be an integer >= 0, got {frame!r}")
        if frame in frames:
            raise VoxelTrackError(path, f"frame {frame} appears twice")
        people = np.zeros((0, expected, 3))
        if "people" in entry:
            if not isinstance(entry["people"], list):
                raise VoxelTrackError(path, f"frame {frame}: 'people' must be a list")
            kps = []
            for p, person in enumerate(entry["people"]):
                if not isinstance(person, Mapping) or "keypoints" not in person:
                    raise VoxelTrackError(path, f"frame {frame}: people[{p}] has no 'keypoints'")
                kps.append(_points(path, f"frame {frame}: people[{p}].keypoints", person["keypoints"], expected))
            if kps:
                people = np.stack(kps)
        candidates = None
        if "candidates" in entry:
            given = entry["candidates"]
            if not isinstance(given, list) or len(given) != expected:
                got = len(given) if isinstance(given, list) else "no list"
                raise VoxelTrackError(
                    path,
                    f"frame {frame}: 'candidates' needs one list per joint of {layout} ({expected}), got {got}",
                )
            candidates = [_points(path, f"frame {frame}: candidates[{j}]", c, None) for j, c in enumerate(given)]
        frames[frame] = _convert(people, candidates, layout)
        raw[frame] = np.concatenate([people.reshape(-1, 3), *(candidates if candidates is not None else [])])
    check_inside_image(path, size, raw)
    return Detections(camera=camera or path.stem, image_size=size, frames=frames)


def save_detections(path: str | Path, detections: Detections) -> None:
    """Write detections as a native file in the ``panoptic15`` layout (the 15 joints), atomically."""
    frames = []
    for frame in sorted(detections.frames):
        fd = detections.frames[frame]
        entry: dict[str, Any] = {"frame": int(frame)}
        if any(len(c) for c in fd.candidates):
            entry["candidates"] = [np.round(c, 3).tolist() for c in fd.candidates]
        if len(fd.people):
            entry["people"] = [{"keypoints": np.round(p, 3).tolist()} for p in fd.people]
        frames.append(entry)
    doc = {
        "format": FORMAT,
        "layout": "panoptic15",
        "image_size": list(detections.image_size),
        "frames": frames,
    }
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    write_text(Path(path), json.dumps(doc, separators=(",", ":")))


# --- OpenPose JSON folders ----------------------------------------------------------------------------------


def load_openpose_folder(folder: str | Path, *, image_size: tuple[int, int], camera: str | None = None) -> Detections:
    """Read OpenPose's per-frame ``*_keypoints.json`` files (BODY_25 or COCO-18, ``pose_keypoints_2d``).

    The frame number is the file name's last run of digits (``video_000000000012_keypoints.json`` -> 12) when
    every name has one, else the position in sorted order. OpenPose does not store the image size: pass it.
    """
    folder = Path(folder)
    files = sorted(folder.glob("*_keypoints.json"))
    if not files:
        raise VoxelTrackError(folder, "no OpenPose *_keypoints.json files in this folder")
    numbers = [_trailing_number(f.name.removesuffix("_keypoints.json")) for f in files]
    if all(n is not None for n in numbers) and len(set(numbers)) == len(numbers):
        order = [int(n) for n in numbers if n is not None]
        first = min(order)
        frame_numbers = [n - first for n in order]  # OpenPose counts from the video's first frame
    else:
        frame_numbers = list(range(len(files)))
    size = _image_size(folder, image_size)
    frames: dict[int, FrameDetections] = {}
    raw: dict[int, np.ndarray] = {}
    for frame, file in zip(frame_numbers, files, strict=True):
        data = _read_json(file)
        if not isinstance(data, Mapping) or not isinstance(data.get("people"), list):
            raise VoxelTrackError(file, "not an OpenPose keypoints file (no 'people' list)")
        kps, layout = [], None
        for p, person in enumerate(data["people"]):
            flat = person.get("pose_keypoints_2d") if isinstance(person, Mapping) else None
            if not isinstance(flat, list):
                raise VoxelTrackError(file, f"people[{p}] has no 'pose_keypoints_2d' list")
            this = _OPENPOSE_LAYOUTS.get(len(flat))
            if this is None:
                raise VoxelTrackError(
                    file,
                    f"people[{p}]: pose_keypoints_2d has {len(flat)} numbers; expected 75 (BODY_25) or 54 (COCO)",
                )
            if layout is not None and this != layout:
                raise VoxelTrackError(file, "people of one frame use different layouts")
            layout = this
            kps.append(_points(file, f"people[{p}].pose_keypoints_2d", flat, len(LAYOUT_JOINTS[this])))
        if layout is None:
            continue  # nobody detected in this frame
        frames[frame] = _convert(np.stack(kps), None, layout)
        raw[frame] = np.concatenate(kps, axis=0)
    check_inside_image(folder, size, raw)
    return Detections(camera=camera or folder.name, image_size=size, frames=frames)


# --- COCO keypoint results ----------------------------------------------------------------------------------


def load_coco_results(
    path: str | Path,
    *,
    image_size: tuple[int, int],
    camera: str | None = None,
    frame_of_image: Mapping[int, int] | None = None,
    min_score: float = 0.0,
) -> Detections:
    """Read COCO keypoint results ``[{image_id, category_id, keypoints (51), score}, ...]`` (COCO-17).

    ``frame_of_image`` maps image_id to frame; by default the image_id is the frame number. Results whose
    ``score`` is below ``min_score`` are dropped; image ids missing from ``frame_of_image`` are an error.
    """
    path = Path(path)
    data = _read_json(path)
    if not isinstance(data, list):
        raise VoxelTrackError(path, "COCO keypoint results must be a JSON list of {image_id, keypoints, score}")
    per_frame: dict[int, list[np.ndarray]] = {}
    for i, result in enumerate(data):
        if not isinstance(result, Mapping):
            raise VoxelTrackError(path, f"result [{i}] is not an object")
        for key in ("image_id", "keypoints"):
            if key not in result:
                raise VoxelTrackError(path, f"result [{i}]: missing field {key!r}")
        if float(result.get("score", 1.0)) < min_score:
            continue
        image_id = int(result["image_id"])
        if frame_of_image is None:
            frame = image_id
        elif image_id in frame_of_image:
            frame = int(frame_of_image[image_id])
        else:
            raise VoxelTrackError(path, f"result [{i}]: image_id {image_id} has no frame in the given mapping")
        kp = _points(path, f"result [{i}].keypoints", result["keypoints"], len(LAYOUT_JOINTS["coco17"]))
        # The third slot holds a confidence (results) or a visibility flag 0/1/2 (annotations): clip it.
        kp[:, 2] = np.clip(kp[:, 2], 0.0, 1.0)
        per_frame.setdefault(frame, []).append(kp)
    size = _image_size(path, image_size)
    check_inside_image(path, size, {f: np.concatenate(k, axis=0) for f, k in per_frame.items()})
    frames = {f: _convert(np.stack(k), None, "coco17") for f, k in sorted(per_frame.items())}
    return Detections(camera=camera or path.stem, image_size=size, frames=frames)


# --- checks and helpers -------------------------------------------------------------------------------------


def check_inside_image(path: Path, image_size: tuple[int, int], points_by_frame: Mapping[int, np.ndarray]) -> None:
    """Raise when detected points (score > 0) lie far outside the image: a wrong ``image_size``, normalised or
    scaled pixels. ``points_by_frame`` maps frame -> (N, 3) points as the file gives them."""
    w, h = image_size
    lo = np.array([-0.5 - _OUTSIDE_MARGIN * w, -0.5 - _OUTSIDE_MARGIN * h])
    hi = np.array([w - 0.5 + _OUTSIDE_MARGIN * w, h - 0.5 + _OUTSIDE_MARGIN * h])
    outside, first, total, largest = 0, None, 0, 0.0
    for frame in sorted(points_by_frame):
        points = points_by_frame[frame]
        points = points[points[:, 2] > 0, :2]  # (N, 2); undetected joints are often (0, 0)
        total += len(points)
        if len(points):
            largest = max(largest, float(np.abs(points).max()))
        bad = np.any((points < lo) | (points > hi), axis=1)
        if bad.any():
            outside += int(bad.sum())
            if first is None:
                first = (frame, points[bad][0])
    if first is not None:
        frame, point = first
        raise VoxelTrackError(
            path,
            f"{outside} of {total} detected points lie far outside the {w}x{h} image "
            f"(first in frame {frame}: ({point[0]:.1f}, {point[1]:.1f})); check image_size",
        )
    if total >= 10 and largest <= 1.5 and min(w, h) > 16:
        raise VoxelTrackError(path, "all coordinates lie in [0, 1]: they look normalised, but must be pixels")


def _convert(people: np.ndarray, candidates: list[np.ndarray] | None, layout: str) -> FrameDetections:
    converted = convert_keypoints(people, layout) if len(people) else np.zeros((0, NUM_JOINTS, 3))
    peaks = _empty_candidates()
    if candidates is not None:  # convert_candidates takes nested lists or (N, 3) arrays alike
        peaks = convert_candidates(candidates, layout)  # type: ignore[arg-type]
    return FrameDetections(people=converted, candidates=peaks)


def _read_json(path: Path) -> Any:
    if not path.is_file():
        raise VoxelTrackError(path, "file not found")
    try:
        return json.loads(path.read_text(encoding="utf-8-sig"))
    except UnicodeDecodeError:
        raise VoxelTrackError(path, "not a UTF-8 text file") from None
    except json.JSONDecodeError as e:
        raise VoxelTrackError(path, f"malformed JSON at line {e.lineno} column {e.colno}: {e.msg}") from None


def _require(path: Path, data: Mapping[str, Any], key: str) -> Any:
    if key not in data:
        raise VoxelTrackError(path, f"missing field {key!r}")
    return data[key]


def _layout(path: Path, layout: Any) -> str:
    if layout not in LAYOUT_JOINTS:
        raise VoxelTrackError(path, f"unknown layout {layout!r}; valid layouts: {', '.join(LAYOUTS)}")
    return str(layout)


def _image_size(path: Path, value: Any) -> tuple[int, int]:
    try:
        w, h = (float(v) for v in value)
    except (TypeError, ValueError):
        raise VoxelTrackError(path, f"image_size must be [width, height], got {value!r}") from None
    if not (w >= 1 and h >= 1 and w == int(w) and h == int(h)):
        raise VoxelTrackError(path, f"image_size must be two positive whole numbers, got {value!r}")
    return int(w), int(h)


def _points(path: Path, where: str, value: Any, count: int | None) -> np.ndarray:
    """(x, y, score) triples as (N, 3); ``count`` the required N (None: any). Accepts nested or flat lists."""
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise VoxelTrackError(path, f"{where}: not a list of [x, y, score] numbers") from None
    if array.size % 3 != 0 or (array.ndim == 2 and array.shape[1] != 3) or array.ndim > 2:
        raise VoxelTrackError(path, f"{where}: expected [x, y, score] triples, got shape {list(array.shape)}")
    array = array.reshape(-1, 3)
    if count is not None and len(array) != count:
        raise VoxelTrackError(path, f"{where}: {len(array)} joints, the layout has {count}")
    if not np.all(np.isfinite(array)):
        raise VoxelTrackError(path, f"{where}: holds a NaN or infinite value")
    return array


def _trailing_number(stem: str) -> int | None:
    match = re.search(r"(\d+)(?!.*\d)", stem)
    return int(match.group(1)) if match else None


def detections_from_arrays(
    camera: str,
    image_size: tuple[int, int],
    people_by_frame: Mapping[int, np.ndarray],
    *,
    layout: str = "panoptic15",
) -> Detections:
    """Detections from keypoint arrays (P, K, 3) per frame in ``layout`` (for converters and tests)."""
    joints = len(LAYOUT_JOINTS[layout])
    frames = {
        int(f): _convert(np.asarray(p, dtype=np.float64).reshape(-1, joints, 3), None, layout)
        for f, p in people_by_frame.items()
    }
    return Detections(camera=camera, image_size=(int(image_size[0]), int(image_size[1])), frames=frames)


__all__ = [
    "Detections",
    "FrameDetections",
    "load_detections",
    "save_detections",
    "load_openpose_folder",
    "load_coco_results",
    "detections_from_arrays",
    "ungrouped",
]

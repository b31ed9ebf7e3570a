"""Camera calibrations in the formats capture rigs ship them in, read into world-mm ``Camera`` objects.

Every loader returns cameras in the file's own world frame scaled to millimetres: cm and m are multiplied out,
the axes are never rotated (the capture space carries any rotation, see ``volume.Space``). Which way is up is
reported, not applied (``Calibration.up_axis``).

Formats, auto-detected from the content (and the suffix where the content says too little):

- ``voxelpose``: VoxelPose JSON ``{name: {R, T, fx, fy, cx, cy, k, p}}``, T the camera centre in mm,
  ``x_cam = R (X - T)``; optionally wrapped in one outer key whose value is such a dict or a list (cameras
  then named "0", "1", ...). No image size: it is inferred from the principal point.
- ``panoptic``: CMU Panoptic JSON ``{"cameras": [{name, type, resolution, K, distCoef, R, t}]}``, t in cm,
  world y down.
- ``4d-association``: ``{name: {K (9), RT (12, row-major [R|t], metres), imgSize}}``.
- ``opencv``: OpenCV/EasyMocap ``intri.yml`` + ``extri.yml`` (``names``, ``K_x``, ``dist_x``, ``Rot_x`` or the
  Rodrigues ``R_x``, ``T_x`` in metres), read with ``cv2.FileStorage``.
- ``toml``: anipose / Pose2Sim TOML (``[cam_N]`` with name, size, matrix, distortions, Rodrigues rotation,
  translation); metres by Pose2Sim's convention, mm when the rig's size says so (anipose boards are often
  measured in mm).
- ``qualisys``: Qualisys ``.qca.txt`` XML, read by the rules Pose2Sim's ``calibration.read_qca`` uses.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..camera import Camera
from ..errors import VoxelTrackError
from . import calibration_formats as formats
from .atomic import write_text

FORMATS: tuple[str, ...] = ("voxelpose", "panoptic", "4d-association", "opencv", "toml", "qualisys")
FORMAT_NAMES = (
    "VoxelPose JSON, CMU Panoptic JSON, 4D-association JSON, OpenCV/EasyMocap intri.yml + extri.yml, "
    "anipose/Pose2Sim TOML, Qualisys .qca.txt"
)
_MM_PER_UNIT = {"mm": 1.0, "cm": 10.0, "m": 1000.0}


@dataclass(frozen=True)
class Calibration:
    """Cameras of one rig, in the calibration's world frame, mm.

    ``format`` is one of ``FORMATS``; ``source_units`` the file's length unit ("mm", "cm" or "m") before
    scaling; ``up_axis`` the world's up direction as best known ("+z", "-y", ...): stated by the format
    (Panoptic) or guessed from how the cameras are held. ``inferred_image_size`` names the cameras whose image
    size the file did not give (guessed from the principal point; a session replaces it with its sources').
    """

    cameras: tuple[Camera, ...]
    format: str
    source_units: str
    up_axis: str
    inferred_image_size: frozenset[str] = frozenset()

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.cameras)

    def camera(self, name: str) -> Camera:
        for cam in self.cameras:
            if cam.name == name:
                return cam
        raise KeyError(f"no camera {name!r}; cameras: {', '.join(self.names)}")


def load_calibration(path: str | Path, *, cameras: Sequence[str] | None = None) -> Calibration:
    """Read a calibration file of any supported format (see the module doc) into world-mm cameras.

    ``path`` is the file; for OpenCV/EasyMocap it may be either of ``intri.yml`` / ``extri.yml`` or their
    folder.
    ``cameras`` picks and orders a subset by name (default: all; for Panoptic, all HD cameras).
    Raises ``VoxelTrackError`` naming the file and the problem.
    """
    path = Path(path)
    if path.is_dir():
        intri, extri = formats.find_opencv_pair(path)
        if intri is None or extri is None:
            raise VoxelTrackError(path, f"no calibration file in this folder (expected one of: {FORMAT_NAMES})")
        path = intri
    if not path.is_file():
        raise VoxelTrackError(path, "calibration file not found")
    fmt, raw = _detect(path)
    if fmt == "voxelpose":
        cams, units, stated_up = formats.read_voxelpose(path, raw), "mm", None
    elif fmt == "panoptic":
        cams, units, stated_up = formats.read_panoptic(path, raw, hd_only=cameras is None), "cm", "-y"
    elif fmt == "4d-association":
        cams, units, stated_up = formats.read_4d_association(path, raw), "m", None
    elif fmt == "opencv":
        cams, units = formats.read_opencv(path)
        stated_up = None
    elif fmt == "toml":
        cams, units = formats.read_toml(path, raw)
        stated_up = None
    else:
        cams, units, stated_up = formats.read_qualisys(path, raw), "mm", None
    if not cams:
        raise VoxelTrackError(path, "the calibration holds no cameras")
    _check_unique(path, [c.camera.name for c in cams])
    if cameras is not None:
        by_name = {c.camera.name: c for c in cams}
        missing = [n for n in cameras if n not in by_name]
        if missing:
            raise VoxelTrackError(
                path, f"no camera named {', '.join(map(repr, missing))}; cameras: {', '.join(by_name)}"
            )
        cams = [by_name[n] for n in cameras]
    scale = _MM_PER_UNIT[units]
    scaled = tuple(formats.scale_camera(c.camera, scale) for c in cams)
    up = stated_up or guess_up_axis(scaled)
    inferred = frozenset(c.camera.name for c in cams if c.size_inferred)
    return Calibration(cameras=scaled, format=fmt, source_units=units, up_axis=up, inferred_image_size=inferred)


def save_calibration(path: str | Path, cameras: Iterable[Camera], *, format: str = "voxelpose") -> None:
    """Write world-mm cameras as ``format`` ("voxelpose", "4d-association" or "toml"), atomically.

    VoxelPose JSON has no image size field: a reader infers it from the principal point.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    cams = list(cameras)
    if format == "voxelpose":
        text = json.dumps({c.name: formats.voxelpose_entry(c) for c in cams}, indent=2)
    elif format == "4d-association":
        text = json.dumps({c.name: formats.association_entry(c) for c in cams}, indent=2)
    elif format == "toml":
        text = formats.toml_text(cams)
    else:
        raise ValueError(f"cannot write calibration format {format!r}; writable: voxelpose, 4d-association, toml")
    write_text(path, text)


def guess_up_axis(cameras: Sequence[Camera]) -> str:
    """The world axis ("+z", "-y", ...) closest to the mean 'up' of the camera images.

    Cameras are nearly always mounted upright, so the image's up direction (-y of the camera frame) in world
    coordinates, averaged over the rig, points roughly against gravity.
    """
    ups = np.stack([-cam.R[1] for cam in cameras])  # (V, 3) image-up directions in world coordinates
    mean = ups.mean(axis=0)
    axis = int(np.argmax(np.abs(mean)))
    return ("+" if mean[axis] >= 0 else "-") + "xyz"[axis]


def up_vector(up_axis: str) -> np.ndarray:
    """ "+z" -> (0, 0, 1), "-y" -> (0, -1, 0), ..."""
    if len(up_axis) != 2 or up_axis[0] not in "+-" or up_axis[1] not in "xyz":
        raise ValueError(f"up axis must be one of +x -x +y -y +z -z, got {up_axis!r}")
    v = np.zeros(3)
    v["xyz".index(up_axis[1])] = 1.0 if up_axis[0] == "+" else -1.0
    return v


def _detect(path: Path) -> tuple[str, Any]:
    """(format, parsed content) of a calibration file; raises for anything it cannot tell."""
    name = path.name.lower()
    if name.endswith((".yml", ".yaml")):
        return "opencv", None
    try:
        text = path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError:
        raise VoxelTrackError(path, f"not a text file, so not a known calibration format ({FORMAT_NAMES})") from None
    head = text.lstrip()[:200]
    if name.endswith(".toml"):
        return "toml", formats.parse_toml(path, text)
    if head.startswith("<") and "calibration" in head:
        return "qualisys", formats.parse_xml(path, text)
    if head.startswith(("{", "[")) or name.endswith(".json"):
        try:
            data = json.loads(text)
        except json.JSONDecodeError as e:
            raise VoxelTrackError(path, f"malformed JSON at line {e.lineno} column {e.colno}: {e.msg}") from None
        fmt = _json_format(data)
        if fmt is None:
            raise VoxelTrackError(path, f"not a known calibration format (expected {FORMAT_NAMES})")
        return fmt, data
    raise VoxelTrackError(path, f"not a known calibration format (expected {FORMAT_NAMES})")


def _json_format(data: Any) -> str | None:
    """The JSON format ``data`` is meant to be. Decided by the fields that mark a format, so that a camera
    lacking a required field is reported as such rather than as an unknown format."""
    if isinstance(data, Mapping) and isinstance(data.get("cameras"), list):
        entries = [c for c in data["cameras"] if isinstance(c, Mapping)]
        if any("K" in c and ("R" in c or "t" in c) for c in entries):
            return "panoptic"
    if not isinstance(data, Mapping) or not data:
        return None
    values = list(data.values())
    if all(isinstance(v, Mapping) for v in values) and any("RT" in v for v in values):
        return "4d-association"
    if formats.voxelpose_entries(data) is not None:
        return "voxelpose"
    return None


def _check_unique(path: Path, names: list[str]) -> None:
    seen: set[str] = set()
    for n in names:
        if n in seen:
            raise VoxelTrackError(path, f"camera name {n!r} appears twice")
        seen.add(n)

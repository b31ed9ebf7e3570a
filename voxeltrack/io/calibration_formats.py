"""Readers and writers of the single calibration formats (dispatch and the public API: ``calibration.py``).

Readers return cameras in the file's own length unit (``t`` in cm for Panoptic, m for 4D-association, ...);
``calibration.load_calibration`` scales them to mm. Every failure is a ``VoxelTrackError`` naming the file.
"""

from __future__ import annotations

import json
import re
import tomllib
import xml.etree.ElementTree as ET
from collections.abc import Mapping, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any, NamedTuple

import cv2
import numpy as np

from ..camera import Camera
from ..errors import VoxelTrackError

# Image sizes of common cameras and of the public multi-view datasets; an image size guessed from the
# principal point snaps to the nearest of these (principal points sit only roughly at the image centre).
_COMMON_SIZES: tuple[tuple[int, int], ...] = (
    (360, 288), (640, 480), (720, 480), (720, 576), (800, 600), (960, 540), (1024, 768),
    (1032, 776), (1280, 720), (1280, 960), (1280, 1024), (1600, 1200), (1920, 1080), (1920, 1200),
    (2048, 1536), (2048, 2048), (2560, 1440), (3840, 2160), (1080, 1920), (1088, 1920), (720, 1280),
)  # fmt: skip
_SNAP_TOLERANCE = 0.12  # relative, per side
_ROTATION_TOLERANCE = 1e-2  # max |R R^T - I|; looser than float noise, tighter than a wrong matrix
_TOML_SKIP = ("metadata", "capture_volume", "charuco", "checkerboard")


class ReadCamera(NamedTuple):
    camera: Camera  # t in the file's unit
    size_inferred: bool  # image size guessed from the principal point


# --- shared checks --------------------------------------------------------------------------------


def _numbers(path: Path, where: str, value: Any, count: int) -> np.ndarray:
    """``value`` as ``count`` finite floats, or a one-line error naming the camera and field."""
    try:
        array = np.asarray(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise VoxelTrackError(path, f"{where} is not a list of numbers") from None
    if array.size != count:
        raise VoxelTrackError(path, f"{where} has {array.size} numbers, expected {count}")
    if not np.all(np.isfinite(array)):
        raise VoxelTrackError(path, f"{where} holds a NaN or infinite value")
    return array


def _field(path: Path, camera: str, entry: Mapping[str, Any], key: str) -> Any:
    if key not in entry:
        raise VoxelTrackError(path, f"camera {camera!r}: missing field {key!r}")
    return entry[key]


def _rotation(path: Path, camera: str, R: np.ndarray) -> np.ndarray:
    R = R.reshape(3, 3)
    error = float(np.abs(R @ R.T - np.eye(3)).max())
    if error > _ROTATION_TOLERANCE or np.linalg.det(R) < 0:
        raise VoxelTrackError(path, f"camera {camera!r}: R is not a rotation matrix (|R R^T - I| = {error:.3g})")
    return R


def _camera(path: Path, name: str, K, R, t, dist, size: tuple[int, int] | None) -> ReadCamera:
    K = np.asarray(K, dtype=np.float64).reshape(3, 3)
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise VoxelTrackError(path, f"camera {name!r}: focal lengths must be positive, got {K[0, 0]}, {K[1, 1]}")
    inferred = size is None
    if size is None:
        size = _inferred_size(K)
    if size[0] <= 0 or size[1] <= 0:
        raise VoxelTrackError(path, f"camera {name!r}: image size must be positive, got {size[0]}x{size[1]}")
    cam = Camera(name=name, K=K, R=_rotation(path, name, np.asarray(R)), t=t, image_size=size, dist=dist)
    return ReadCamera(cam, inferred)


def infer_image_size(Ks: Sequence[np.ndarray]) -> tuple[int, int] | None:
    """(W, H) of the image that principal points most plausibly belong to: about (2 cx + 1, 2 cy + 1).

    Takes the intrinsics (3, 3) of cameras expected to share one size and returns the common size that fits
    them all (within 12% per side), or None when none does.
    """
    best, best_err = None, _SNAP_TOLERANCE
    for cw, ch in _COMMON_SIZES:
        err = max(max(abs(2 * K[0, 2] + 1 - cw) / cw, abs(2 * K[1, 2] + 1 - ch) / ch) for K in Ks)
        if err < best_err:
            best, best_err = (cw, ch), err
    return best


def _inferred_size(K: np.ndarray) -> tuple[int, int]:
    snapped = infer_image_size([K])
    if snapped is not None:
        return snapped
    return (max(2, int(round(K[0, 2] + 0.5)) * 2), max(2, int(round(K[1, 2] + 0.5)) * 2))


def scale_camera(camera: Camera, mm_per_unit: float) -> Camera:
    """The camera with its world in mm: only the translation carries length."""
    return replace(camera, t=camera.t * mm_per_unit)


def guess_length_unit(centers: np.ndarray) -> str:
    """ "m" or "mm" for camera centres (V, 3) in a format that does not state its unit.

    Real rigs spread their cameras over 1-30 m: a median distance from the rig's centroid above 50 units can
    only be millimetres, below it only metres.
    """
    spread = np.linalg.norm(centers - centers.mean(axis=0), axis=1) if len(centers) > 1 else np.linalg.norm(centers)
    return "mm" if float(np.median(spread)) > 50 else "m"


def _distortion(path: Path, where: str, value: Any) -> np.ndarray:
    array = np.asarray(value if value is not None else [], dtype=np.float64).reshape(-1)
    if not np.all(np.isfinite(array)):
        raise VoxelTrackError(path, f"{where} holds a NaN or infinite value")
    if array.size > 5 and np.any(array[5:] != 0):
        raise VoxelTrackError(
            path, f"{where} has {array.size} coefficients; only OpenCV's k1 k2 p1 p2 k3 model is supported"
        )
    return array[:5]


# --- VoxelPose JSON -----------------------------------------------------------------------------------------


_VOXELPOSE_KEYS = ("R", "T", "fx", "fy", "cx", "cy")


def _voxelpose_like(entry: Any) -> bool:
    return isinstance(entry, Mapping) and "R" in entry and "T" in entry


def voxelpose_entries(data: Mapping[str, Any]) -> list[tuple[str, Any]] | None:
    """(name, entry) pairs of a VoxelPose file, plain ``{name: {...}}`` or wrapped in one outer key whose
    value is such a dict or a list (then named "0", "1", ...); None when ``data`` is not VoxelPose at all."""
    values = list(data.values())
    if all(isinstance(v, Mapping) for v in values) and any(_voxelpose_like(v) for v in values):
        return [(str(k), v) for k, v in data.items()]
    if len(data) == 1:
        inner = values[0]
        if isinstance(inner, Mapping):
            return voxelpose_entries(inner) if inner else None
        if isinstance(inner, list) and inner and any(_voxelpose_like(v) for v in inner):
            return [(str(i), v) for i, v in enumerate(inner)]
    return None


def read_voxelpose(path: Path, data: Mapping[str, Any]) -> list[ReadCamera]:
    cams = []
    for name, e in voxelpose_entries(data) or []:
        if not isinstance(e, Mapping):
            raise VoxelTrackError(path, f"camera {name!r} is not an object")
        for key in _VOXELPOSE_KEYS:
            _field(path, name, e, key)
        where = f"camera {name!r}"
        R = _numbers(path, f"{where}: R", e["R"], 9).reshape(3, 3)
        T = _numbers(path, f"{where}: T", e["T"], 3)  # camera centre, mm
        f = [float(_numbers(path, f"{where}: {k}", e[k], 1)[0]) for k in ("fx", "fy", "cx", "cy")]
        k = _numbers(path, f"{where}: k", e.get("k", [0, 0, 0]), 3)
        p = _numbers(path, f"{where}: p", e.get("p", [0, 0]), 2)
        K = np.array([[f[0], 0.0, f[2]], [0.0, f[1], f[3]], [0.0, 0.0, 1.0]])
        dist = np.array([k[0], k[1], p[0], p[1], k[2]])
        cams.append(_camera(path, str(name), K, R, -R @ T, dist, None))
    # The format has no image size. A rig's cameras are usually alike, so one size that fits every principal
    # point beats a per-camera guess; a session replaces it with its sources' real size anyway.
    common = infer_image_size([c.camera.K for c in cams])
    if common is not None:
        cams = [ReadCamera(replace(c.camera, image_size=common), True) for c in cams]
    return cams


def voxelpose_entry(cam: Camera) -> dict[str, Any]:
    k1, k2, p1, p2, k3 = (float(c) for c in cam.dist)
    return {
        "R": cam.R.tolist(),
        "T": [[float(c)] for c in cam.center],
        "fx": float(cam.K[0, 0]),
        "fy": float(cam.K[1, 1]),
        "cx": float(cam.K[0, 2]),
        "cy": float(cam.K[1, 2]),
        "k": [[k1], [k2], [k3]],
        "p": [[p1], [p2]],
    }


# --- CMU Panoptic JSON --------------------------------------------------------------------------------------


def read_panoptic(path: Path, data: Mapping[str, Any], *, hd_only: bool) -> list[ReadCamera]:
    entries = list(data["cameras"])
    if hd_only and any(isinstance(e, Mapping) and e.get("type") == "hd" for e in entries):
        entries = [e for e in entries if e.get("type") == "hd"]
    cams = []
    for i, e in enumerate(entries):
        if not isinstance(e, Mapping):
            raise VoxelTrackError(path, f"cameras[{i}] is not an object")
        name = str(e.get("name", i))
        where = f"camera {name!r}"
        K = _numbers(path, f"{where}: K", _field(path, name, e, "K"), 9)
        R = _numbers(path, f"{where}: R", _field(path, name, e, "R"), 9)
        t = _numbers(path, f"{where}: t", _field(path, name, e, "t"), 3)  # cm
        dist = _distortion(path, f"{where}: distCoef", e.get("distCoef"))
        size = None
        if "resolution" in e:
            res = _numbers(path, f"{where}: resolution", e["resolution"], 2)
            size = (int(res[0]), int(res[1]))
        cams.append(_camera(path, name, K, R, t, dist, size))
    return cams


# --- 4D-association JSON ------------------------------------------------------------------------------------


def read_4d_association(path: Path, data: Mapping[str, Any]) -> list[ReadCamera]:
    cams = []
    for name, e in data.items():
        where = f"camera {name!r}"
        K = _numbers(path, f"{where}: K", _field(path, name, e, "K"), 9)
        RT = _numbers(path, f"{where}: RT", _field(path, name, e, "RT"), 12).reshape(3, 4)  # [R | t], t in metres
        size = None
        if "imgSize" in e:
            s = _numbers(path, f"{where}: imgSize", e["imgSize"], 2)
            size = (int(s[0]), int(s[1]))
        dist_key = next((k for k in ("distCoeff", "distCoef", "dist", "distortion") if k in e), None)
        dist = _distortion(path, f"{where}: {dist_key}", e.get(dist_key) if dist_key else None)
        cams.append(_camera(path, str(name), K, RT[:, :3], RT[:, 3], dist, size))
    return cams


def association_entry(cam: Camera) -> dict[str, Any]:
    RT = np.concatenate([cam.R, cam.t[:, None] / 1000.0], axis=1)  # metres
    entry = {"K": cam.K.reshape(-1).tolist(), "RT": RT.reshape(-1).tolist(), "imgSize": list(cam.image_size)}
    if np.any(cam.dist != 0):  # not in the original files (undistorted rigs); read back by this reader
        entry["distCoeff"] = cam.dist.tolist()
    return entry


# --- OpenCV / EasyMocap intri.yml + extri.yml ---------------------------------------------------------------


def find_opencv_pair(folder: Path) -> tuple[Path | None, Path | None]:
    def first(stem: str) -> Path | None:
        return next(
            (folder / f"{stem}{ext}" for ext in (".yml", ".yaml") if (folder / f"{stem}{ext}").is_file()),
            None,
        )

    return first("intri"), first("extri")


def _open_storage(path: Path) -> cv2.FileStorage:
    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    except cv2.error as e:
        message = str(e).strip().splitlines()[-1] if str(e).strip() else "unreadable"
        raise VoxelTrackError(path, f"malformed OpenCV YAML: {message}") from None
    if not fs.isOpened():
        raise VoxelTrackError(path, "cannot open as OpenCV YAML")
    return fs


def _names(path: Path, fs: cv2.FileStorage) -> list[str]:
    node = fs.getNode("names")
    if node.empty() or not node.isSeq():
        raise VoxelTrackError(path, "missing the 'names' list of cameras (EasyMocap layout: names, K_<name>, ...)")
    return [node.at(i).string() for i in range(node.size())]


def _mat(path: Path, fs: cv2.FileStorage, key: str) -> np.ndarray | None:
    node = fs.getNode(key)
    if node.empty():
        return None
    mat = node.mat()
    if mat is None:
        raise VoxelTrackError(path, f"{key} is not an opencv-matrix")
    return np.asarray(mat, dtype=np.float64)


def read_opencv(path: Path) -> tuple[list[ReadCamera], str]:
    stem = path.name.split(".")[0]
    if stem not in ("intri", "extri"):
        raise VoxelTrackError(path, "OpenCV calibrations come as intri.yml + extri.yml; name the files so")
    intri_path, extri_path = find_opencv_pair(path.parent)
    if intri_path is None or extri_path is None:
        missing = "extri.yml" if intri_path is not None else "intri.yml"
        raise VoxelTrackError(path, f"{missing} is missing next to it (OpenCV calibrations need both files)")
    intri, extri = _open_storage(intri_path), _open_storage(extri_path)
    names = _names(intri_path, intri)
    extri_names = set(_names(extri_path, extri))
    cams = []
    for name in names:
        if name not in extri_names:
            raise VoxelTrackError(extri_path, f"camera {name!r} of intri.yml is missing")
        K = _mat(intri_path, intri, f"K_{name}")
        if K is None:
            raise VoxelTrackError(intri_path, f"camera {name!r}: missing K_{name}")
        K = _numbers(intri_path, f"K_{name}", K, 9)
        dist = _distortion(intri_path, f"dist_{name}", _mat(intri_path, intri, f"dist_{name}"))
        rot = _mat(extri_path, extri, f"Rot_{name}")
        if rot is None:
            rvec = _mat(extri_path, extri, f"R_{name}")
            if rvec is None:
                raise VoxelTrackError(extri_path, f"camera {name!r}: missing Rot_{name} and R_{name}")
            rot = cv2.Rodrigues(_numbers(extri_path, f"R_{name}", rvec, 3))[0]
        R = _numbers(extri_path, f"Rot_{name}", rot, 9)
        T = _mat(extri_path, extri, f"T_{name}")
        if T is None:
            raise VoxelTrackError(extri_path, f"camera {name!r}: missing T_{name}")
        t = _numbers(extri_path, f"T_{name}", T, 3)
        h, w = intri.getNode(f"H_{name}"), intri.getNode(f"W_{name}")
        size = None if h.empty() or w.empty() else (int(w.real()), int(h.real()))
        cams.append(_camera(intri_path, name, K, R, t, dist, size))
    units = guess_length_unit(np.stack([c.camera.center for c in cams])) if cams else "m"
    return cams, units


# --- anipose / Pose2Sim TOML --------------------------------------------------------------------------------


def parse_toml(path: Path, text: str) -> dict[str, Any]:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise VoxelTrackError(path, f"malformed TOML: {e}") from None


def read_toml(path: Path, data: Mapping[str, Any]) -> tuple[list[ReadCamera], str]:
    sections = [(k, v) for k, v in data.items() if isinstance(v, Mapping) and k not in _TOML_SKIP]
    if not sections:
        raise VoxelTrackError(path, "no camera sections ([cam_1] with matrix, rotation, translation)")
    cams = []
    for key, e in sections:
        name = str(e.get("name", key))
        where = f"camera {name!r}"
        if e.get("fisheye", False):
            raise VoxelTrackError(path, f"{where} uses the fisheye model; only OpenCV's pinhole model is supported")
        K = _numbers(path, f"{where}: matrix", _field(path, name, e, "matrix"), 9)
        rvec = _numbers(path, f"{where}: rotation", _field(path, name, e, "rotation"), 3)  # Rodrigues
        t = _numbers(path, f"{where}: translation", _field(path, name, e, "translation"), 3)
        dist = _distortion(path, f"{where}: distortions", e.get("distortions"))
        size = None
        if "size" in e:
            s = _numbers(path, f"{where}: size", e["size"], 2)
            size = (int(round(s[0])), int(round(s[1])))
        cams.append(_camera(path, name, K, cv2.Rodrigues(rvec)[0], t, dist, size))
    return cams, guess_length_unit(np.stack([c.camera.center for c in cams]))


def toml_text(cameras: Sequence[Camera]) -> str:
    """Pose2Sim's layout (translation in metres)."""
    lines = []
    for i, cam in enumerate(cameras, start=1):
        rvec = cv2.Rodrigues(cam.R)[0].reshape(-1)
        K = cam.K
        lines += [
            f"[cam_{i}]",
            f"name = {json.dumps(cam.name)}",
            f"size = [ {cam.image_size[0]}.0, {cam.image_size[1]}.0]",
            f"matrix = [ [ {float(K[0, 0])!r}, 0.0, {float(K[0, 2])!r}], [ 0.0, {float(K[1, 1])!r}, "
            f"{float(K[1, 2])!r}], [ 0.0, 0.0, 1.0]]",
            "distortions = [ " + ", ".join(repr(float(d)) for d in cam.dist) + "]",
            "rotation = [ " + ", ".join(repr(float(r)) for r in rvec) + "]",
            "translation = [ " + ", ".join(repr(float(c) / 1000.0) for c in cam.t) + "]",
            "fisheye = false",
            "",
        ]
    lines += ["[metadata]", "adjusted = false", "error = 0.0", ""]
    return "\n".join(lines)


# --- Qualisys .qca.txt --------------------------------------------------------------------------------------


def parse_xml(path: Path, text: str) -> ET.Element:
    try:
        return ET.fromstring(text.encode("utf-8"))
    except ET.ParseError as e:
        raise VoxelTrackError(path, f"malformed XML: {e}") from None


def _attr(path: Path, name: str, tag: ET.Element | None, key: str) -> float:
    if tag is None or key not in tag.attrib:
        where = "" if tag is None else f"<{tag.tag}> "
        raise VoxelTrackError(path, f"camera {name!r}: {where}missing {key!r}")
    try:
        return float(tag.attrib[key])
    except ValueError:
        raise VoxelTrackError(path, f"camera {name!r}: {key}={tag.attrib[key]!r} is not a number") from None


def read_qualisys(path: Path, root: ET.Element) -> list[ReadCamera]:
    """Pose2Sim's rules (``calibration.read_qca``, binning 1): video cameras only (model "video" or "none"),
    sorted by name in natural order; intrinsics in 1/64 sensor units offset by the video field of view; the
    transform is the camera's pose in the world (rotation by columns, centre in mm), its axes turned by pi
    about x to reach OpenCV's camera frame."""
    cams: list[ReadCamera] = []
    for tag in root.findall("cameras/camera"):
        name = tag.attrib.get("serial", str(len(cams)))
        if not any(m in tag.attrib.get("model", "").lower() for m in ("video", "none")):
            continue
        fov, intr, tr = tag.find("fov_video"), tag.find("intrinsic"), tag.find("transform")
        left, top = _attr(path, name, fov, "left"), _attr(path, name, fov, "top")
        w = _attr(path, name, fov, "right") - left + 1
        h = _attr(path, name, fov, "bottom") - top + 1

        def a(key: str, tag: ET.Element | None = intr, name: str = name) -> float:
            return _attr(path, name, tag, key)

        K = np.array(
            [
                [a("focalLengthU") / 64, 0.0, a("centerPointU") / 64 - left],
                [0.0, a("focalLengthV") / 64, a("centerPointV") / 64 - top],
                [0.0, 0.0, 1.0],
            ]
        )
        # Pose2Sim divides the distortion coefficients by 64 as well; followed here so both read alike.
        dist = np.array(
            [a(k) / 64 for k in ("radialDistortion1", "radialDistortion2")]
            + [a(k) / 64 for k in ("tangentalDistortion1", "tangentalDistortion2")]
        )
        M = np.array([[a(f"r{i}{j}", tr) for j in (1, 2, 3)] for i in (1, 2, 3)])
        center = np.array([a(k, tr) for k in ("x", "y", "z")])  # mm
        R = np.diag([1.0, -1.0, -1.0]) @ M
        cams.append(_camera(path, name, K, R, -R @ center, dist, (int(w), int(h))))
    return sorted(cams, key=lambda c: _natural_key(c.camera.name))


def _natural_key(name: str) -> list[Any]:
    return [int(p) if p.isdigit() else p.lower() for p in re.split(r"(\d+)", name)]

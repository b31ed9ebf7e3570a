"""Exports of (corrected) tracks and readers for each: tracks.json, CSV, OpenSim TRC, EasyMocap keypoints3d.

- tracks.json: CONTRACT.md section 3 (``tracks.write_tracks``), world mm.
- CSV: header ``frame,id,joint,x,y,z``, one row per joint of each person of each frame, world mm; frames
  with nobody have no rows, and scores are not kept.
- TRC (OpenSim, as Pose2Sim writes it): one file ``<stem>_P<id>.trc`` per track, markers = joints (Pose2Sim's
  names by default: Neck, Nose, CHip, LShoulder, ...), rows from the track's first to its last frame with
  empty fields where it is absent, ``Frame#`` = frame number + 1, ``Time`` = frame / rate. Coordinates in
  metres (``Units`` m, the default) or mm, rotated so that OpenSim's Y is the world's up axis (OpenSim is
  Y-up): for a z-up world this is Pose2Sim's ``zup2yup``, (X, Y, Z)_osim = (y, z, x)_world; other up axes
  are in ``_R_osim_world``. The rotation is proper (no mirroring), so left stays left.
- EasyMocap keypoints3d: a folder of ``000000.json`` ... (named by frame number), each
  ``[{"id": int, "keypoints3d": [[x, y, z, conf], ...]}]`` in metres, world axes unchanged, in OpenPose
  BODY_25 order by default (what EasyMocap's tools draw); joints the tracks lack get zeros and conf 0, and
  every joint of a person gets the person's score as conf.

Every file is written atomically; a folder export (TRC, EasyMocap) is built beside its target and swapped in
whole, and refuses to replace a folder that holds files of another kind.
"""

from __future__ import annotations

import csv
import json
import re
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import skeleton
from ..errors import VoxelTrackError
from ..tracks import FrameTracks, Tracks, read_tracks, write_tracks
from . import atomic

__all__ = [
    "TrcFile",
    "read_csv",
    "read_easymocap",
    "read_trc",
    "read_trc_folder",
    "read_tracks",
    "up_axis",
    "write_csv",
    "write_easymocap",
    "write_trc",
    "write_tracks",
]

CSV_HEADER = ("frame", "id", "joint", "x", "y", "z")
_UNIT_MM = {"m": 1000.0, "mm": 1.0, "cm": 10.0}
_AXES = ("+x", "-x", "+y", "-y", "+z", "-z")


# --- CSV ------------------------------------------------------------------------------------------------


def write_csv(path: str | Path, tracks: Tracks) -> None:
    """One row ``frame,id,joint,x,y,z`` (world mm, 0.01 mm) per joint of each person."""
    names = tracks.joint_names
    with atomic.atomic_file(path, "w") as f:
        f.write(",".join(CSV_HEADER) + "\n")
        for ft in tracks:
            for pid, joints in zip(ft.ids.tolist(), ft.joints, strict=True):
                f.writelines(
                    f"{ft.frame},{pid},{name},{x:.2f},{y:.2f},{z:.2f}\n"
                    for name, (x, y, z) in zip(names, joints.tolist(), strict=True)
                )


def read_csv(path: str | Path, *, score: float = float("nan")) -> Tracks:
    """Tracks from a CSV written by ``write_csv`` (rows of one person may come in any joint order).

    Only frames with rows appear (``Tracks.with_frames`` adds the empty ones); scores are ``score``.
    """
    path = Path(path)
    people: dict[tuple[int, int], dict[str, list[float]]] = {}
    names: list[str] = []
    try:
        with open(path, newline="", encoding="utf-8") as f:
            rows = csv.reader(f)
            header = next(rows, None)
            if header is None or tuple(h.strip() for h in header) != CSV_HEADER:
                raise VoxelTrackError(path, f"the header must be {','.join(CSV_HEADER)}, got {header}")
            for n, row in enumerate(rows, start=2):
                if not row:
                    continue
                if len(row) != 6:
                    raise VoxelTrackError(path, f"line {n}: 6 fields expected, got {len(row)}")
                try:
                    key = (int(row[0]), int(row[1]))
                    xyz = [float(v) for v in row[3:]]
                except ValueError:
                    raise VoxelTrackError(path, f"line {n}: frame and id must be integers, x y z numbers") from None
                joint = row[2]
                if joint not in names:
                    names.append(joint)
                person = people.setdefault(key, {})
                if joint in person:
                    raise VoxelTrackError(path, f"line {n}: joint {joint} of id {key[1]} in frame {key[0]} twice")
                person[joint] = xyz
    except (OSError, UnicodeDecodeError) as e:
        raise VoxelTrackError(path, f"cannot read ({e})") from None
    for (frame, pid), person in people.items():
        if len(person) != len(names):
            missing = ", ".join(n for n in names if n not in person)
            raise VoxelTrackError(path, f"id {pid} in frame {frame} lacks joint(s) {missing}")
    by_frame: dict[int, list[tuple[int, np.ndarray]]] = {}
    for (frame, pid), person in people.items():
        by_frame.setdefault(frame, []).append((pid, np.array([person[n] for n in names])))
    return _tracks_from(path, by_frame, names, lambda frame, pid: score)


# --- TRC ------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TrcFile:
    """One TRC file read back into the world frame: ``points`` (T, M, 3) world mm, NaN where absent."""

    frames: np.ndarray  # (T,) frame numbers (Frame# - 1)
    markers: tuple[str, ...]  # (M,)
    points: np.ndarray  # (T, M, 3) world mm
    frame_rate: float
    units: str


def up_axis(R_world_space: np.ndarray) -> str:
    """The world axis ("+z", "-y", ...) nearest to the up direction of ``Space.R_world_space``."""
    up = np.asarray(R_world_space, dtype=np.float64)[:, 2]
    k = int(np.argmax(np.abs(up)))
    return ("+" if up[k] > 0 else "-") + "xyz"[k]


def _R_osim_world(up: str) -> np.ndarray:
    """Rotation (3, 3) from world axes to OpenSim's Y-up axes, for a world whose up axis is ``up``."""
    if up not in _AXES:
        raise ValueError(f"up must be one of {', '.join(_AXES)}, got {up!r}")
    s = 1.0 if up[0] == "+" else -1.0
    a = "xyz".index(up[1])
    e = np.eye(3)
    # Y = s e_a, Z = e_(a+1), X = Y x Z = s e_(a+2): a proper rotation; for +z it is (y, z, x).
    return np.stack([s * e[(a + 2) % 3], s * e[a], e[(a + 1) % 3]])


def _marker_name(joint: str) -> str:
    """Pose2Sim's marker name of a joint: ``l_big_toe`` -> ``LBigToe``, ``mid_hip`` -> ``CHip``."""
    if joint == "mid_hip":
        return "CHip"
    return "".join(part.capitalize() for part in joint.split("_"))


def _joint_name(marker: str) -> str:
    if marker == "CHip":
        return "mid_hip"
    return "_".join(w.lower() for w in re.findall(r"[A-Z][a-z0-9]*|[a-z0-9]+", marker))


def write_trc(
    folder: str | Path,
    tracks: Tracks,
    *,
    frame_rate: float,
    stem: str = "tracks",
    units: str = "m",
    up: str = "+z",
    marker_names: str = "pose2sim",
) -> list[Path]:
    """One TRC per track id into ``folder`` (replaced whole); returns the files written.

    ``up`` is the world's up axis ("+z" for Shelf/Campus-style worlds, "-y" for CMU Panoptic; see
    ``up_axis``). ``marker_names`` is "pose2sim" (Neck, CHip, LShoulder, ...) or "joints" (the joint names).
    """
    if units not in ("m", "mm"):
        raise ValueError(f"units must be 'm' or 'mm', got {units!r}")
    if marker_names not in ("pose2sim", "joints"):
        raise ValueError(f"marker_names must be 'pose2sim' or 'joints', got {marker_names!r}")
    if not frame_rate > 0:
        raise ValueError(f"frame_rate must be positive, got {frame_rate}")
    R = _R_osim_world(up)
    scale = 1.0 / _UNIT_MM[units]
    markers = [_marker_name(j) if marker_names == "pose2sim" else j for j in tracks.joint_names]
    decimals = 6 if units == "m" else 3
    names = [f"{stem}_P{int(pid)}.trc" for pid in tracks.ids]

    def build(tmp: Path) -> None:
        for pid, name in zip(tracks.ids.tolist(), names, strict=True):
            frames, joints, _ = tracks.trajectory(pid)
            span = np.arange(frames[0], frames[-1] + 1)
            points = np.full((span.size, len(markers), 3), np.nan)
            points[frames - span[0]] = joints @ R.T * scale
            lines = [
                f"PathFileType\t4\t(X/Y/Z)\t{name}",
                "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames",
                f"{frame_rate:g}\t{frame_rate:g}\t{span.size}\t{len(markers)}\t{units}\t{frame_rate:g}"
                f"\t{span[0] + 1}\t{span.size}",
                "Frame#\tTime\t" + "\t\t\t".join(markers) + "\t\t",
                "\t\t" + "\t".join(f"X{i}\tY{i}\tZ{i}" for i in range(1, len(markers) + 1)),
            ]
            for f, row in zip(span.tolist(), points.reshape(span.size, -1), strict=True):
                values = "\t".join("" if np.isnan(v) else f"{v:.{decimals}f}" for v in row)
                lines.append(f"{f + 1}\t{f / frame_rate:.6f}\t{values}")
            (tmp / name).write_text("\n".join(lines) + "\n", encoding="utf-8")

    _replace_folder(Path(folder), build, lambda p: p.suffix == ".trc", kind="TRC files")
    return [Path(folder) / n for n in names]


def read_trc(path: str | Path, *, up: str = "+z") -> TrcFile:
    """A TRC file's markers, turned back into the world frame (``up`` as given to ``write_trc``), in mm."""
    path = Path(path)
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as e:
        raise VoxelTrackError(path, f"cannot read ({e})") from None
    if len(lines) < 5 or not lines[0].startswith("PathFileType"):
        raise VoxelTrackError(path, "not a TRC file (no PathFileType header line)")
    info = dict(zip(lines[1].split("\t"), lines[2].split("\t"), strict=False))
    units = info.get("Units", "").strip()
    if units not in _UNIT_MM:
        raise VoxelTrackError(path, f"Units must be one of {', '.join(_UNIT_MM)}, got {units!r}")
    try:
        rate = float(info["DataRate"])
    except (KeyError, ValueError):
        raise VoxelTrackError(path, "DataRate missing or not a number") from None
    markers = tuple(m for m in lines[3].split("\t")[2:] if m.strip())
    frames, rows = [], []
    for n, line in enumerate(lines[5:], start=6):
        if not line.strip():
            continue
        fields = line.split("\t")
        values = fields[2 : 2 + 3 * len(markers)]
        values += [""] * (3 * len(markers) - len(values))
        try:
            frames.append(int(float(fields[0])) - 1)
            rows.append([float(v) if v.strip() else np.nan for v in values])
        except ValueError:
            raise VoxelTrackError(path, f"line {n}: Frame# and coordinates must be numbers") from None
    points = np.array(rows, dtype=np.float64).reshape(len(rows), len(markers), 3) * _UNIT_MM[units]
    points = points @ _R_osim_world(up)  # OpenSim axes -> world (R is orthonormal: inverse = transpose)
    return TrcFile(np.array(frames, dtype=np.int64), markers, points, rate, units)


def read_trc_folder(folder: str | Path, *, up: str = "+z") -> Tracks:
    """Tracks from the ``<stem>_P<id>.trc`` files of a folder written by ``write_trc``; scores are NaN."""
    folder = Path(folder)
    files = sorted(folder.glob("*_P*.trc"))
    pattern = re.compile(r".*_P(\d+)\.trc$")
    by_frame: dict[int, list[tuple[int, np.ndarray]]] = {}
    names: list[str] | None = None
    for file in files:
        match = pattern.match(file.name)
        if match is None:
            continue
        trc = read_trc(file, up=up)
        joints = [_joint_name(m) if m not in skeleton.JOINTS else m for m in trc.markers]
        if names is None:
            names = joints
        elif joints != names:
            raise VoxelTrackError(file, f"markers differ from those of the other files ({', '.join(trc.markers)})")
        for f, pts in zip(trc.frames.tolist(), trc.points, strict=True):
            if not np.all(np.isnan(pts)):
                by_frame.setdefault(f, []).append((int(match.group(1)), pts))
    if names is None:
        raise VoxelTrackError(folder, "no <name>_P<id>.trc files here")
    return _tracks_from(folder, by_frame, names, lambda frame, pid: float("nan"))


# --- EasyMocap keypoints3d ------------------------------------------------------------------------------


def write_easymocap(folder: str | Path, tracks: Tracks, *, layout: str = "body25") -> None:
    """A folder of per-frame ``NNNNNN.json`` files (one per frame of ``tracks``, also empty ones), metres.

    ``layout`` is "body25" (OpenPose BODY_25 order, what EasyMocap's tools expect) or "panoptic15" (the
    tracks' own joint order, extra joints included).
    """
    order = _layout_joints(layout, tracks.joint_names)
    index = {name: i for i, name in enumerate(tracks.joint_names)}
    source = np.array([index.get(name, -1) for name in order])  # (K,) -1: the tracks lack this joint

    def build(tmp: Path) -> None:
        for ft in tracks:
            people = []
            for pid, score, joints in zip(ft.ids.tolist(), ft.scores.tolist(), ft.joints, strict=True):
                kp = np.zeros((len(order), 4))
                have = source >= 0
                kp[have, :3] = joints[source[have]] / 1000.0
                kp[have, 3] = score if np.isfinite(score) else 1.0
                people.append({"id": pid, "keypoints3d": np.round(kp, 6).tolist()})
            (tmp / f"{ft.frame:06d}.json").write_text(json.dumps(people, separators=(",", ":")), encoding="utf-8")

    _replace_folder(Path(folder), build, lambda p: re.fullmatch(r"\d+\.json", p.name) is not None, kind="frames")


def read_easymocap(folder: str | Path, *, layout: str | None = None) -> Tracks:
    """Tracks from a keypoints3d folder; ``layout`` (body25 / panoptic15) is told by the joint count when not
    given. A person's score is the mean conf of the 15 joints."""
    folder = Path(folder)
    files = sorted(folder.glob("*.json"), key=lambda p: p.stem)
    if not files:
        raise VoxelTrackError(folder, "no keypoints3d .json files here")
    by_frame: dict[int, list[tuple[int, np.ndarray]]] = {}
    scores: dict[tuple[int, int], float] = {}
    order: tuple[str, ...] | None = None
    for file in files:
        if not file.stem.isdigit():
            raise VoxelTrackError(file, "keypoints3d files are named by frame number (000000.json)")
        try:
            people = json.loads(file.read_text(encoding="utf-8"))
            frame = int(file.stem)
            for person in people:
                kp = np.asarray(person["keypoints3d"], dtype=np.float64)
                if kp.ndim != 2 or kp.shape[1] != 4:
                    raise ValueError("keypoints3d must be [[x, y, z, conf], ...]")
                if order is None:
                    given = layout or {25: "body25", 15: "panoptic15"}.get(kp.shape[0])
                    if given is None:
                        raise ValueError(f"{kp.shape[0]} joints: pass layout= (body25 or panoptic15)")
                    order = _layout_joints(given, skeleton.JOINTS)
                if kp.shape[0] != len(order):
                    raise ValueError(f"{kp.shape[0]} joints where the other people have {len(order)}")
                rows = [order.index(j) for j in skeleton.JOINTS]
                pid = int(person["id"])
                by_frame.setdefault(frame, []).append((pid, kp[rows, :3] * 1000.0))
                scores[(frame, pid)] = float(kp[rows, 3].mean())
        except VoxelTrackError:
            raise
        except (OSError, ValueError, KeyError, TypeError) as e:
            raise VoxelTrackError(file, f"not a keypoints3d file ({e})") from None
        by_frame.setdefault(frame, [])
    return _tracks_from(folder, by_frame, list(skeleton.JOINTS), lambda frame, pid: scores[(frame, pid)])


def _layout_joints(layout: str, joint_names: tuple[str, ...]) -> tuple[str, ...]:
    if layout == "body25":
        return skeleton.LAYOUT_JOINTS["body25"]
    if layout == "panoptic15":
        return tuple(joint_names)
    raise ValueError(f"layout must be 'body25' or 'panoptic15', got {layout!r}")


# --- shared ---------------------------------------------------------------------------------------------


def _tracks_from(
    source: Path,
    by_frame: dict[int, list[tuple[int, np.ndarray]]],
    names: list[str],
    score: Callable[[int, int], float],
) -> Tracks:
    frames = []
    for f in sorted(by_frame):
        people = sorted(by_frame[f], key=lambda p: p[0])
        ids = np.array([p[0] for p in people], dtype=np.int64)
        joints = np.array([p[1] for p in people], dtype=np.float64).reshape(-1, len(names), 3)
        try:
            frames.append(FrameTracks(f, ids, np.array([score(f, int(i)) for i in ids]), joints))
        except ValueError as e:
            raise VoxelTrackError(source, str(e)) from None
    try:
        return Tracks(tuple(frames), tuple(names))
    except ValueError as e:
        raise VoxelTrackError(source, str(e)) from None


def _replace_folder(folder: Path, build: Callable[[Path], None], allowed: Callable[[Path], bool], *, kind: str):
    if folder.exists():
        if not folder.is_dir():
            raise VoxelTrackError(folder, "exists and is not a folder")
        foreign = sorted(p.name for p in folder.iterdir() if not allowed(p))
        if foreign:
            raise VoxelTrackError(
                folder,
                f"holds files other than {kind} ({', '.join(foreign[:3])}); it would be replaced whole",
            )
    folder.parent.mkdir(parents=True, exist_ok=True)
    atomic.remove_stale_siblings(folder)
    tmp = atomic.temp_sibling(folder)
    tmp.mkdir()
    try:
        build(tmp)
        atomic.fsync_tree(tmp)
        atomic.replace_dir(tmp, folder)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise

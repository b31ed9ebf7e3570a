"""The per-run results store: per frame, everything the viewer shows, written crash-safe, read one frame fast.

Layout of a results folder DIR (``voxeltrack run`` writes it; CONTRACT.md section 4):

    DIR/meta.json     {"format": "voxeltrack.results/1", session, cameras, space, joints, frame_rate, config}
    DIR/tracks.json   the run's tracks (CONTRACT.md section 3)
    DIR/frames.bin    one record per frame, back to back (layout below)
    DIR/index.npy     (T, 3) int64: frame number, byte offset, byte length of each record, by frame number

A record is ``b"VTF1"``, a little-endian uint32 header length, a JSON header (frame, linking decision, and
for each array its name, dtype, shape, offset and length), then the arrays' raw bytes, each at an 8-byte
aligned offset from the end of the header. One ``pread`` and a few ``np.frombuffer`` calls read a frame; a
measured comparison with one ``.npz`` per frame (same content, 50k voxels) read 0.14 ms against 1.3 ms, and a
single data file needs one fsync at the end instead of one per frame.

Crash safety: ``ResultsWriter`` builds the folder under a hidden temporary sibling name and ``finish()``
swaps it into place atomically (``atomic.replace_dir``), tracks.json included. A run killed before that
leaves the previous results untouched; its temporary folder is removed by the next writer.
"""

from __future__ import annotations

import json
import os
import shutil
import struct
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .. import skeleton
from ..camera import Camera
from ..errors import VoxelTrackError
from ..poses import Poses3D
from ..tracks import NO_TRACK, FrameTracks, Tracks, read_tracks, write_tracks
from ..volume import Space
from . import atomic

FORMAT = "voxeltrack.results/1"
_MAGIC = b"VTF1"
_FILES = ("meta.json", "tracks.json", "frames.bin", "index.npy")

# On-disk dtype of each array of a record. Poses and occlusion in float32 (sub-micrometre at 10 m); voxel
# indices int16 and values float16 keep 50k active voxels at 450 kB.
_DTYPES: dict[str, np.dtype] = {
    "joints": np.dtype("<f4"),
    "scores": np.dtype("<f4"),
    "track_ids": np.dtype("<i8"),
    "root_peaks": np.dtype("<f4"),
    "root_scores": np.dtype("<f4"),
    "voxel_index": np.dtype("<i2"),
    "voxel_value": np.dtype("<f2"),
    "voxel_joint": np.dtype("u1"),
    "occlusion_weights": np.dtype("<f4"),
    "occlusion_boxes": np.dtype("<f4"),
    "occlusion_depth": np.dtype("<f4"),
}


@dataclass(frozen=True)
class RunMeta:
    """What a run was made from and with. ``cameras`` in the calibration's world (mm), ``space`` the capture
    space whose voxel indices the records' ``voxel_index`` uses, ``config`` the tracker and pipeline settings
    as JSON-able values (written as they are, for a person to read)."""

    session: str
    cameras: tuple[Camera, ...]
    space: Space
    joint_names: tuple[str, ...] = skeleton.JOINTS
    frame_rate: float | None = None
    config: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "cameras", tuple(self.cameras))
        object.__setattr__(self, "joint_names", tuple(self.joint_names))

    @property
    def camera_names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.cameras)


@dataclass(frozen=True)
class FrameRecord:
    """What the viewer shows for one frame. World mm throughout; P people, K root peaks, N active voxels,
    V views (in ``RunMeta.cameras`` order).

    ``track_ids`` (P,) is the track of each pose, ``NO_TRACK`` (-1) for a pose no confirmed track holds. ``voxel_index``
    (N, 3) are integer voxel indices (x, y, z) of ``RunMeta.space``, ``voxel_value`` (N,) the thresholded
    feature there (the largest over joints), ``voxel_joint`` (N,) the joint that has it. Occlusion per pose
    and view, as ``occlusion.Occlusion`` defines it: ``occlusion_weights`` (P, V) in [0, 1],
    ``occlusion_boxes`` (P, V, 4) full-image pixels (u0, v0, u1, v1), ``occlusion_depth`` (P, V) mm, NaN
    where a pose is not in view; V is 0 when the run did not compute them. ``linking`` is the tracker's
    decision for the frame (e.g. ``tracking.Links.to_json()``), JSON-able.
    """

    frame: int
    poses: Poses3D
    track_ids: np.ndarray  # (P,) int
    root_peaks: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # (K, 3) world mm
    root_scores: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (K,)
    voxel_index: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), np.int16))  # (N, 3)
    voxel_value: np.ndarray = field(default_factory=lambda: np.zeros(0, np.float16))  # (N,)
    voxel_joint: np.ndarray = field(default_factory=lambda: np.zeros(0, np.uint8))  # (N,)
    # Empty by default: (P, 0), (P, 0, 4), (P, 0), no views.
    occlusion_weights: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))  # (P, V)
    occlusion_boxes: np.ndarray = field(default_factory=lambda: np.zeros((0, 0, 4)))  # (P, V, 4) pixels
    occlusion_depth: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))  # (P, V) mm
    linking: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        P = len(self.poses)
        set_ = object.__setattr__
        set_(self, "frame", int(self.frame))
        set_(self, "track_ids", np.asarray(self.track_ids, dtype=np.int64).reshape(-1))
        set_(self, "root_peaks", np.asarray(self.root_peaks, dtype=np.float64).reshape(-1, 3))
        set_(self, "root_scores", np.asarray(self.root_scores, dtype=np.float64).reshape(-1))
        index = np.asarray(self.voxel_index).reshape(-1, 3)
        if index.size and (index.min() < np.iinfo(np.int16).min or index.max() > np.iinfo(np.int16).max):
            raise ValueError(f"frame {self.frame}: voxel indices do not fit int16")
        set_(self, "voxel_index", index.astype(np.int16, copy=False))
        set_(self, "voxel_value", np.asarray(self.voxel_value, dtype=np.float16).reshape(-1))
        joint = np.asarray(self.voxel_joint).reshape(-1)
        if joint.size and (joint.min() < 0 or joint.max() > 255):
            raise ValueError(f"frame {self.frame}: voxel joints must be in 0..255")
        set_(self, "voxel_joint", joint.astype(np.uint8, copy=False))
        V = np.shape(self.occlusion_weights)[-1]
        for name, tail in (("occlusion_weights", ()), ("occlusion_boxes", (4,)), ("occlusion_depth", ())):
            arr = np.asarray(getattr(self, name), dtype=np.float64)
            if arr.size == 0 and V == 0:
                arr = arr.reshape(P, 0, *tail)
            if arr.shape != (P, V, *tail):
                raise ValueError(f"frame {self.frame}: {name} must be {(P, V, *tail)}, got {arr.shape}")
            set_(self, name, arr)
        if self.track_ids.shape[0] != P:
            raise ValueError(f"frame {self.frame}: {self.track_ids.shape[0]} track ids for {P} poses")
        if self.root_scores.shape[0] != self.root_peaks.shape[0]:
            raise ValueError(f"frame {self.frame}: {len(self.root_scores)} scores for {len(self.root_peaks)} peaks")
        if not (self.voxel_index.shape[0] == self.voxel_value.shape[0] == self.voxel_joint.shape[0]):
            raise ValueError(f"frame {self.frame}: voxel index, value and joint counts differ")

    @property
    def num_views(self) -> int:
        return int(self.occlusion_weights.shape[1])

    def frame_tracks(self) -> FrameTracks:
        """The tracked poses of this frame (those with a track id), as tracks.json holds them."""
        keep = self.track_ids != NO_TRACK
        return FrameTracks(self.frame, self.track_ids[keep], self.poses.scores[keep], self.poses.joints[keep])


# --- writing --------------------------------------------------------------------------------------------


class ResultsWriter:
    """Writes a results folder. Use as a context manager; nothing reaches ``out_dir`` before ``finish()``.

    ``with ResultsWriter(out_dir, meta) as w: w.write(record) ...; w.finish()``. Leaving the block without
    ``finish()`` (an exception, a bug) discards what was written and keeps the previous results.
    """

    def __init__(self, out_dir: str | Path, meta: RunMeta) -> None:
        self.out_dir = Path(out_dir)
        self.meta = meta
        _check_replaceable(self.out_dir)
        self.out_dir.parent.mkdir(parents=True, exist_ok=True)
        atomic.remove_stale_siblings(self.out_dir)
        self._tmp = atomic.temp_sibling(self.out_dir)
        self._tmp.mkdir()
        self._data = open(self._tmp / "frames.bin", "wb")  # noqa: SIM115 (closed in finish/abort)
        self._index: list[tuple[int, int, int]] = []
        self._frames: list[FrameTracks] = []
        self._written: set[int] = set()
        self._done = False

    def __enter__(self) -> ResultsWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        if not self._done:
            self.abort()

    def write(self, record: FrameRecord) -> None:
        """Append one frame's record (frames may come in any order, each once)."""
        if self._done:
            raise RuntimeError("this results writer is finished")
        V = record.num_views
        if V not in (0, len(self.meta.cameras)):
            n = len(self.meta.cameras)
            raise ValueError(f"frame {record.frame}: occlusion for {V} views, but the run has {n} cameras")
        J = len(self.meta.joint_names)
        if len(record.poses) and record.poses.joints.shape[1] != J:
            raise ValueError(f"frame {record.frame}: poses have {record.poses.joints.shape[1]} joints, not {J}")
        index = record.voxel_index
        if index.size and (index.min() < 0 or np.any(index.max(axis=0) >= np.asarray(self.meta.space.shape))):
            shape = self.meta.space.shape
            raise ValueError(f"frame {record.frame}: voxel index outside the space of shape {shape}")
        if record.frame in self._written:
            raise ValueError(f"frame {record.frame} was written already")
        blob = _encode(record)
        self._written.add(record.frame)
        offset = self._data.tell()
        self._data.write(blob)
        self._index.append((record.frame, offset, len(blob)))
        self._frames.append(record.frame_tracks())

    def tracked(self) -> Tracks:
        """The tracked poses of the records written so far, frame by frame."""
        J = len(self.meta.joint_names)
        frames = sorted(self._frames, key=lambda ft: ft.frame)
        frames = [ft if len(ft) else FrameTracks.empty(ft.frame, J) for ft in frames]
        return Tracks(tuple(frames), self.meta.joint_names)

    def finish(self, tracks: Tracks | None = None) -> Path:
        """Publish the folder: ``tracks`` (default: the tracked poses of the records written) go to
        tracks.json; everything is fsync'd, then swapped into ``out_dir`` in one atomic step."""
        if self._done:
            raise RuntimeError("this results writer is finished")
        index = np.array(sorted(self._index), dtype=np.int64).reshape(-1, 3)
        if tracks is None:
            tracks = self.tracked()
        self._data.flush()
        os.fsync(self._data.fileno())
        self._data.close()
        np.save(self._tmp / "index.npy", index)
        (self._tmp / "meta.json").write_text(json.dumps(_meta_to_json(self.meta), indent=1) + "\n")
        write_tracks(self._tmp / "tracks.json", tracks)
        atomic.fsync_tree(self._tmp)
        _check_replaceable(self.out_dir)
        atomic.replace_dir(self._tmp, self.out_dir)
        self._done = True
        return self.out_dir

    def abort(self) -> None:
        """Discard what was written; ``out_dir`` keeps its previous content."""
        self._done = True
        self._data.close()
        shutil.rmtree(self._tmp, ignore_errors=True)


def _check_replaceable(out_dir: Path) -> None:
    # The whole folder is replaced, so it must hold nothing but results: ``--out SESSION`` by mistake must not
    # delete a session.
    if not out_dir.exists():
        return
    if not out_dir.is_dir():
        raise VoxelTrackError(out_dir, "exists and is not a folder; choose another output folder")
    foreign = sorted(p.name for p in out_dir.iterdir() if p.name not in _FILES)
    if foreign:
        shown = ", ".join(foreign[:3]) + (" ..." if len(foreign) > 3 else "")
        raise VoxelTrackError(
            out_dir,
            f"holds files that are not results ({shown}); the output folder is replaced as a whole,"
            " so choose an empty or new folder",
        )


def _encode(record: FrameRecord) -> bytes:
    arrays: dict[str, Any] = {
        "joints": record.poses.joints,
        "scores": record.poses.scores,
        "track_ids": record.track_ids,
        "root_peaks": record.root_peaks,
        "root_scores": record.root_scores,
        "voxel_index": record.voxel_index,
        "voxel_value": record.voxel_value,
        "voxel_joint": record.voxel_joint,
        "occlusion_weights": record.occlusion_weights,
        "occlusion_boxes": record.occlusion_boxes,
        "occlusion_depth": record.occlusion_depth,
    }
    chunks, entries, offset = [], [], 0
    for name, value in arrays.items():
        data = np.ascontiguousarray(value, dtype=_DTYPES[name]).tobytes()
        entries.append([name, _DTYPES[name].str, list(np.shape(value)), offset, len(data)])
        chunks.append(data)
        pad = -len(data) % 8
        chunks.append(b"\0" * pad)
        offset += len(data) + pad
    try:
        linking = json.loads(json.dumps(dict(record.linking), default=_json_default, allow_nan=False))
    except (TypeError, ValueError) as e:
        raise ValueError(f"frame {record.frame}: the linking decision is not JSON-able ({e})") from None
    header = json.dumps({"frame": record.frame, "linking": linking, "arrays": entries}).encode()
    header += b" " * (-(len(header) + 8) % 8)
    return _MAGIC + struct.pack("<I", len(header)) + header + b"".join(chunks)


def _json_default(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"{type(value).__name__} is not JSON-able")


# --- reading --------------------------------------------------------------------------------------------


class ResultsReader:
    """A finished results folder. ``frame(i)`` reads one frame by its frame number; safe across threads."""

    def __init__(self, path: str | Path) -> None:
        self._fd = -1
        path = Path(path)
        if not path.exists() and atomic.previous_name(path).exists():
            path = atomic.previous_name(path)  # a writer died between the two renames of replace_dir
        self.path = path
        if not (path / "meta.json").is_file():
            raise VoxelTrackError(path, "no results here (meta.json missing): run `voxeltrack run` first")
        try:
            doc = json.loads((path / "meta.json").read_text(encoding="utf-8"))
            self.meta = _meta_from_json(doc)
        except (json.JSONDecodeError, UnicodeDecodeError, KeyError, TypeError, ValueError) as e:
            raise VoxelTrackError(path / "meta.json", f"not a valid results meta file ({e})") from None
        try:
            index = np.load(path / "index.npy", allow_pickle=False)
        except (OSError, ValueError) as e:
            raise VoxelTrackError(path / "index.npy", f"cannot read the frame index ({e})") from None
        if index.ndim != 2 or index.shape[1] != 3:
            raise VoxelTrackError(path / "index.npy", f"must be (T, 3), got {index.shape}")
        self._index = index.astype(np.int64)
        self._index.flags.writeable = False
        self._fd = os.open(path / "frames.bin", os.O_RDONLY)

    def __enter__(self) -> ResultsReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1

    def __del__(self) -> None:
        self.close()

    @property
    def num_frames(self) -> int:
        return int(self._index.shape[0])

    @property
    def frame_numbers(self) -> np.ndarray:
        """(T,) frame numbers held, increasing."""
        return self._index[:, 0]

    def frame(self, frame: int) -> FrameRecord:
        """The record of frame number ``frame`` (KeyError if the run has none)."""
        i = int(np.searchsorted(self._index[:, 0], frame))
        if i >= self.num_frames or self._index[i, 0] != frame:
            raise KeyError(f"no frame {frame} in {self.path}")
        _, offset, length = (int(v) for v in self._index[i])
        blob = os.pread(self._fd, length, offset)
        if len(blob) != length or blob[:4] != _MAGIC:
            raise VoxelTrackError(self.path / "frames.bin", f"record of frame {frame} is damaged")
        return _decode(blob)

    def linking(self, frame: int) -> dict[str, Any]:
        """The linking decision of frame ``frame`` alone: reads the record's header, not its arrays (the
        review queue reads every frame's, which the voxels would make ten times slower)."""
        i = int(np.searchsorted(self._index[:, 0], frame))
        if i >= self.num_frames or self._index[i, 0] != frame:
            raise KeyError(f"no frame {frame} in {self.path}")
        _, offset, length = (int(v) for v in self._index[i])
        head = os.pread(self._fd, min(length, 8), offset)
        if len(head) != 8 or head[:4] != _MAGIC:
            raise VoxelTrackError(self.path / "frames.bin", f"record of frame {frame} is damaged")
        (n,) = struct.unpack_from("<I", head, 4)
        return json.loads(os.pread(self._fd, n, offset + 8))["linking"]

    def tracks(self) -> Tracks:
        """The run's tracks.json."""
        return read_tracks(self.path / "tracks.json")


def open_results(path: str | Path) -> ResultsReader:
    """Open a results folder written by ``ResultsWriter``."""
    return ResultsReader(path)


def _decode(blob: bytes) -> FrameRecord:
    (n,) = struct.unpack_from("<I", blob, 4)
    header = json.loads(blob[8 : 8 + n])
    base = 8 + n
    a = {}
    for name, dtype, shape, offset, nbytes in header["arrays"]:
        dt = np.dtype(dtype)
        a[name] = np.frombuffer(blob, dtype=dt, count=nbytes // dt.itemsize, offset=base + offset).reshape(shape)
    return FrameRecord(
        frame=header["frame"],
        poses=Poses3D(joints=a["joints"], scores=a["scores"]),
        track_ids=a["track_ids"],
        root_peaks=a["root_peaks"],
        root_scores=a["root_scores"],
        voxel_index=a["voxel_index"],
        voxel_value=a["voxel_value"],
        voxel_joint=a["voxel_joint"],
        occlusion_weights=a["occlusion_weights"],
        occlusion_boxes=a["occlusion_boxes"],
        occlusion_depth=a["occlusion_depth"],
        linking=header["linking"],
    )


# --- meta.json ------------------------------------------------------------------------------------------


def _meta_to_json(meta: RunMeta) -> dict[str, Any]:
    return {
        "format": FORMAT,
        "session": meta.session,
        "frame_rate": meta.frame_rate,
        "joints": list(meta.joint_names),
        "cameras": [_camera_to_json(c) for c in meta.cameras],
        "space": {
            "center": meta.space.center.tolist(),
            "size": meta.space.size.tolist(),
            "shape": list(meta.space.shape),
            "R_world_space": meta.space.R_world_space.tolist(),
        },
        "config": json.loads(json.dumps(dict(meta.config), default=_json_default)),
    }


def _meta_from_json(doc: dict[str, Any]) -> RunMeta:
    if doc.get("format") != FORMAT:
        raise ValueError(f"format must be {FORMAT!r}, got {doc.get('format')!r}")
    s = doc["space"]
    space = Space(center=s["center"], size=s["size"], shape=tuple(s["shape"]), R_world_space=s["R_world_space"])
    return RunMeta(
        session=str(doc["session"]),
        cameras=tuple(_camera_from_json(c) for c in doc["cameras"]),
        space=space,
        joint_names=tuple(doc["joints"]),
        frame_rate=None if doc.get("frame_rate") is None else float(doc["frame_rate"]),
        config=doc.get("config", {}),
    )


def _camera_to_json(camera: Camera) -> dict[str, Any]:
    return {
        "name": camera.name,
        "K": camera.K.tolist(),
        "R": camera.R.tolist(),
        "t": camera.t.tolist(),
        "image_size": list(camera.image_size),
        "dist": camera.dist.tolist(),
    }


def _camera_from_json(doc: dict[str, Any]) -> Camera:
    w, h = doc["image_size"]
    return Camera(name=str(doc["name"]), K=doc["K"], R=doc["R"], t=doc["t"], image_size=(w, h), dist=doc["dist"])

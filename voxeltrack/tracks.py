"""Tracked 3D poses over a session, and tracks.json (the interchange format of CONTRACT.md section 3).

Coordinates are in the calibration's world frame, in millimetres. A track is the set of people, over frames,
that carry one ``id``; within one frame no two people share an id.

Arrays inside ``FrameTracks`` are read-only, so that edits can share unchanged frames between the old and the
new ``Tracks`` without copying.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from . import skeleton
from .errors import VoxelTrackError
from .io.atomic import atomic_file
from .poses import Poses3D

FORMAT = "voxeltrack.tracks/1"
# The id of a pose that no track holds, wherever ids sit beside untracked poses (the tracker's ``Links``, the
# results store). Never in tracks.json, which holds tracked people only; any integer is an id there, 0 too.
NO_TRACK = -1

# tracks.json stores coordinates rounded to this many decimals of a millimetre (10 um: far below any pose
# error, and it keeps the file about half the size of full float precision).
_MM_DECIMALS = 2
_SCORE_DECIMALS = 4


def _frozen(array: np.ndarray, dtype: Any) -> np.ndarray:
    """``array`` as a read-only array of ``dtype``; copied unless it already is one (then shared)."""
    a = np.asarray(array, dtype=dtype)
    if a.flags.writeable:
        a = a.copy()
        a.flags.writeable = False
    return a


@dataclass(frozen=True, eq=False)
class FrameTracks:
    """The people of one frame: ``ids`` (P,) track identities, ``scores`` (P,) detection confidence,
    ``joints`` (P, J, 3) world mm."""

    frame: int
    ids: np.ndarray  # (P,) int64
    scores: np.ndarray  # (P,) float64
    joints: np.ndarray  # (P, J, 3) world mm

    def __post_init__(self) -> None:
        object.__setattr__(self, "frame", int(self.frame))
        ids = _frozen(np.reshape(self.ids, -1), np.int64)
        scores = _frozen(np.reshape(self.scores, -1), np.float64)
        joints = np.asarray(self.joints, dtype=np.float64)
        if joints.size == 0 and joints.ndim != 3:
            joints = joints.reshape(0, skeleton.NUM_JOINTS, 3)
        joints = _frozen(joints, np.float64)
        object.__setattr__(self, "ids", ids)
        object.__setattr__(self, "scores", scores)
        object.__setattr__(self, "joints", joints)
        if joints.ndim != 3 or joints.shape[2] != 3:
            raise ValueError(f"frame {self.frame}: joints must be (P, J, 3), got {joints.shape}")
        if not (ids.shape[0] == scores.shape[0] == joints.shape[0]):
            raise ValueError(
                f"frame {self.frame}: {ids.shape[0]} ids, {scores.shape[0]} scores, {joints.shape[0]} poses"
            )
        if len(set(ids.tolist())) != ids.size:  # a set: far cheaper than np.unique for a few people
            values, counts = np.unique(ids, return_counts=True)
            raise ValueError(f"frame {self.frame}: id {int(values[counts > 1][0])} is given to two people")

    def __len__(self) -> int:
        return int(self.ids.shape[0])

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, FrameTracks):
            return NotImplemented
        return (
            self.frame == other.frame
            and np.array_equal(self.ids, other.ids)
            and np.array_equal(self.scores, other.scores, equal_nan=True)
            and self.joints.shape == other.joints.shape
            and np.array_equal(self.joints, other.joints, equal_nan=True)
        )

    __hash__ = None  # type: ignore[assignment]

    @property
    def num_joints(self) -> int:
        return int(self.joints.shape[1])

    @property
    def poses(self) -> Poses3D:
        return Poses3D(joints=self.joints, scores=self.scores)

    def index_of(self, track_id: int) -> int | None:
        """Row of ``track_id`` in this frame, or None."""
        rows = np.flatnonzero(self.ids == track_id)
        return int(rows[0]) if rows.size else None

    def select(self, keep: np.ndarray) -> FrameTracks:
        """The people where the bool mask ``keep`` (P,) is true."""
        return FrameTracks(self.frame, self.ids[keep], self.scores[keep], self.joints[keep])

    def with_ids(self, ids: np.ndarray) -> FrameTracks:
        return FrameTracks(self.frame, ids, self.scores, self.joints)

    @classmethod
    def empty(cls, frame: int, num_joints: int = skeleton.NUM_JOINTS) -> FrameTracks:
        return cls(frame, np.zeros(0, np.int64), np.zeros(0), np.zeros((0, num_joints, 3)))


@dataclass(frozen=True, eq=False)
class Tracks:
    """Tracked poses of a session: one ``FrameTracks`` per frame, in increasing frame order.

    ``joint_names`` (J,) starts with the paper's 15 joints (``skeleton.JOINTS``); extra joints may follow.
    ``units`` is always "mm" (world frame of the calibration).
    """

    frames: tuple[FrameTracks, ...]
    joint_names: tuple[str, ...] = skeleton.JOINTS
    units: str = "mm"

    def __post_init__(self) -> None:
        object.__setattr__(self, "frames", tuple(self.frames))
        object.__setattr__(self, "joint_names", tuple(str(n) for n in self.joint_names))
        if self.units != "mm":
            raise ValueError(f"tracks are in mm, got units {self.units!r}")
        if self.joint_names[: skeleton.NUM_JOINTS] != skeleton.JOINTS:
            raise ValueError(f"joint names must start with the 15 joints {', '.join(skeleton.JOINTS)}")
        J = len(self.joint_names)
        previous = None
        for ft in self.frames:
            if len(ft) and ft.num_joints != J:
                raise ValueError(f"frame {ft.frame}: {ft.num_joints} joints, but {J} joint names")
            if previous is not None and ft.frame <= previous:
                raise ValueError(f"frames must increase: frame {ft.frame} follows frame {previous}")
            previous = ft.frame

    def __len__(self) -> int:
        return len(self.frames)

    def __iter__(self) -> Iterator[FrameTracks]:
        return iter(self.frames)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Tracks):
            return NotImplemented
        return self.joint_names == other.joint_names and self.frames == other.frames

    __hash__ = None  # type: ignore[assignment]

    @cached_property
    def frame_numbers(self) -> np.ndarray:
        """(T,) int64, increasing."""
        numbers = np.array([ft.frame for ft in self.frames], dtype=np.int64)
        numbers.flags.writeable = False
        return numbers

    @cached_property
    def ids(self) -> np.ndarray:
        """Every track id that appears in some frame, sorted. (N,) int64"""
        ids = np.unique(self._people_index[1])
        ids.flags.writeable = False
        return ids

    @property
    def num_joints(self) -> int:
        return len(self.joint_names)

    def next_id(self) -> int:
        """An id no track has: one more than the largest (0 for no tracks)."""
        return int(self.ids.max()) + 1 if self.ids.size else 0

    def frame(self, frame: int) -> FrameTracks:
        """The ``FrameTracks`` of frame number ``frame`` (KeyError if the session has no such frame)."""
        i = self.position(frame)
        if i is None:
            raise KeyError(f"no frame {frame} in these tracks")
        return self.frames[i]

    def position(self, frame: int) -> int | None:
        """Index into ``frames`` of frame number ``frame``, or None."""
        i = int(np.searchsorted(self.frame_numbers, frame, side="left"))
        return i if i < len(self.frames) and self.frames[i].frame == frame else None

    def span(self, from_frame: int | None = None, to_frame: int | None = None) -> range:
        """Indices into ``frames`` of the frames numbered ``from_frame`` to ``to_frame``, both included
        (None: from the first / to the last)."""
        numbers = self.frame_numbers
        lo = 0 if from_frame is None else int(np.searchsorted(numbers, from_frame, side="left"))
        hi = len(self.frames) if to_frame is None else int(np.searchsorted(numbers, to_frame, side="right"))
        return range(lo, max(lo, hi))

    def frames_of(self, track_id: int) -> np.ndarray:
        """Frame numbers (T,) where ``track_id`` appears, increasing."""
        return self.frame_numbers[self.rows_of(track_id)]

    def trajectory(self, track_id: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(frames (T,), joints (T, J, 3) world mm, scores (T,))`` of one track, where it appears."""
        frames, joints, scores = [], [], []
        for i in self.rows_of(track_id).tolist():
            ft = self.frames[i]
            row = ft.index_of(track_id)
            assert row is not None
            frames.append(ft.frame)
            joints.append(ft.joints[row])
            scores.append(ft.scores[row])
        J = self.num_joints
        return (
            np.array(frames, dtype=np.int64),
            np.array(joints, dtype=np.float64).reshape(-1, J, 3),
            np.array(scores, dtype=np.float64),
        )

    def replace_frames(self, changed: dict[int, FrameTracks]) -> Tracks:
        """A copy with the frames at the given indices (into ``frames``) replaced."""
        if not changed:
            return self
        frames = list(self.frames)
        J = self.num_joints
        for i, ft in changed.items():
            if ft.frame != frames[i].frame or (len(ft) and ft.num_joints != J):
                raise ValueError(
                    f"frame {frames[i].frame} cannot be replaced by frame {ft.frame}"
                    f" with {ft.num_joints} joints (tracks of {J})"
                )
            frames[i] = ft
        # Only the changed frames need checking: skip __post_init__'s pass over the whole session (an edit
        # then costs in proportion to the frames it touches) and keep the frame numbers, which are unchanged.
        out = object.__new__(Tracks)
        object.__setattr__(out, "frames", tuple(frames))
        object.__setattr__(out, "joint_names", self.joint_names)
        object.__setattr__(out, "units", self.units)
        out.__dict__["frame_numbers"] = self.frame_numbers
        return out

    def rows_of(self, track_id: int) -> np.ndarray:
        """Indices into ``frames`` (increasing) of the frames where ``track_id`` appears."""
        frame_index, ids = self._people_index
        return np.unique(frame_index[ids == track_id])

    @cached_property
    def _people_index(self) -> tuple[np.ndarray, np.ndarray]:
        """(frame index (N,), id (N,)) of every person of every frame, for whole-session id queries."""
        counts = np.array([ft.ids.shape[0] for ft in self.frames], dtype=np.int64)
        ids = np.concatenate([ft.ids for ft in self.frames]) if self.frames else np.zeros(0, np.int64)
        return np.repeat(np.arange(len(self.frames)), counts), ids

    def with_frames(self, frame_numbers: Iterable[int]) -> Tracks:
        """A copy holding exactly ``frame_numbers`` (sorted): frames it lacks are added empty, frames not
        listed are dropped. Use it to make tracks cover every frame of the session, as tracks.json must."""
        wanted = sorted({int(f) for f in frame_numbers})
        frames = []
        for f in wanted:
            i = self.position(f)
            frames.append(self.frames[i] if i is not None else FrameTracks.empty(f, self.num_joints))
        return Tracks(tuple(frames), self.joint_names)

    @classmethod
    def empty(cls, frame_numbers: Iterable[int], joint_names: Sequence[str] = skeleton.JOINTS) -> Tracks:
        J = len(joint_names)
        return cls(tuple(FrameTracks.empty(int(f), J) for f in sorted(frame_numbers)), tuple(joint_names))


# --- tracks.json ----------------------------------------------------------------------------------------


def tracks_to_json(tracks: Tracks) -> dict[str, Any]:
    """The tracks.json document (a JSON-able dict) of ``tracks``."""
    frames = []
    for ft in tracks.frames:
        if not (np.all(np.isfinite(ft.joints)) and np.all(np.isfinite(ft.scores))):
            raise ValueError(f"frame {ft.frame}: tracks.json needs finite joints and scores")
        joints = np.round(ft.joints, _MM_DECIMALS).tolist()
        scores = np.round(ft.scores, _SCORE_DECIMALS).tolist()
        people = [
            {"id": int(i), "score": s, "joints": j} for i, s, j in zip(ft.ids.tolist(), scores, joints, strict=True)
        ]
        frames.append({"frame": ft.frame, "people": people})
    return {"format": FORMAT, "units": "mm", "joints": list(tracks.joint_names), "frames": frames}


def tracks_from_json(doc: Any, *, source: str | Path = "tracks.json") -> Tracks:
    """Parse and check a tracks.json document; bad input raises ``VoxelTrackError`` naming ``source``."""

    def fail(problem: str) -> VoxelTrackError:
        return VoxelTrackError(source, problem)

    if not isinstance(doc, dict):
        raise fail("not a tracks file: the top level must be a JSON object")
    if doc.get("format") != FORMAT:
        raise fail(f"format must be {FORMAT!r}, got {doc.get('format')!r}")
    if doc.get("units", "mm") != "mm":
        raise fail(f"units must be 'mm', got {doc.get('units')!r}")
    names = doc.get("joints")
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        raise fail("'joints' must be a list of joint names")
    if tuple(names[: skeleton.NUM_JOINTS]) != skeleton.JOINTS:
        raise fail(f"'joints' must start with the 15 joints {', '.join(skeleton.JOINTS)}; got {names[:15]}")
    if len(set(names)) != len(names):
        raise fail("'joints' names a joint twice")
    J = len(names)
    raw_frames = doc.get("frames")
    if not isinstance(raw_frames, list):
        raise fail("'frames' must be a list")
    frames: list[FrameTracks] = []
    for k, entry in enumerate(raw_frames):
        where = f"frames[{k}]"
        if not isinstance(entry, dict) or not _is_int(entry.get("frame")):
            raise fail(f"{where} must be an object with an integer 'frame'")
        f = int(entry["frame"])
        if frames and f <= frames[-1].frame:
            raise fail(f"frame {f} follows frame {frames[-1].frame}: frames must be listed once, in order")
        people = entry.get("people", [])
        if not isinstance(people, list):
            raise fail(f"frame {f}: 'people' must be a list")
        parsed = _people_fast(people, J)
        if parsed is None:  # something is wrong: find it, person by person, for the message
            raise fail(_people_problem(f, people, J))
        ids, scores, joints = parsed
        if len(set(ids.tolist())) != ids.size:  # a set: far cheaper than np.unique for a few people
            values, counts = np.unique(ids, return_counts=True)
            raise fail(f"frame {f}: id {int(values[counts > 1][0])} is given to two people")
        frames.append(FrameTracks(f, ids, scores, joints))
    return Tracks(tuple(frames), tuple(names))


def read_tracks(path: str | Path) -> Tracks:
    """Read a tracks.json file (CONTRACT.md section 3)."""
    path = Path(path)
    try:
        with open(path, encoding="utf-8") as f:
            doc = json.load(f)
    except FileNotFoundError:
        raise VoxelTrackError(path, "no such file") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise VoxelTrackError(path, f"not valid JSON ({e})") from None
    return tracks_from_json(doc, source=path)


def write_tracks(path: str | Path, tracks: Tracks) -> None:
    """Write ``tracks`` as tracks.json, atomically (a reader never sees a half-written file)."""
    doc = tracks_to_json(tracks)
    with atomic_file(path, "w") as f:
        # One frame per line: readable, diffable, and still compact.
        head = f'{{"format": {json.dumps(FORMAT)}, "units": "mm", "joints": {json.dumps(doc["joints"])}, '
        f.write(head + '"frames": [')
        for k, frame in enumerate(doc["frames"]):
            f.write(("\n" if k == 0 else ",\n") + json.dumps(frame, separators=(",", ":"), allow_nan=False))
        f.write("\n]}\n")


def _people_fast(people: list[Any], J: int) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """ids (P,), scores (P,), joints (P, J, 3) of a frame's people, or None if anything is off. Checks the
    whole frame at once: per-person checks cost most of the reading time of a long session."""
    try:
        ids = [p["id"] for p in people]
        scores = [p["score"] for p in people]
        joints = np.array([p["joints"] for p in people], dtype=np.float64)
    except (TypeError, KeyError, ValueError):
        return None
    if not all(type(i) is int and i >= 0 for i in ids) or not all(_is_number(s) for s in scores):
        return None
    joints = joints.reshape(-1, J, 3) if joints.size == 0 else joints
    if joints.shape != (len(people), J, 3) or not np.all(np.isfinite(joints)):
        return None
    arrays = (np.array(ids, dtype=np.int64), np.array(scores, dtype=np.float64), joints)
    for a in arrays:
        a.flags.writeable = False  # fresh arrays: FrameTracks may keep them without a copy
    return arrays


def _people_problem(f: int, people: Any, J: int) -> str:
    if not isinstance(people, list):
        return f"frame {f}: 'people' must be a list"
    for p, person in enumerate(people):
        where = f"frame {f}, person {p}"
        if not isinstance(person, dict):
            return f"{where}: must be an object with id, score and joints"
        if not _is_int(person.get("id")) or person["id"] < 0:
            # Negative ids are not track identities (-1 is the library's "no track", ``NO_TRACK``).
            return f"{where}: 'id' must be a non-negative integer, got {person.get('id')!r}"
        if not _is_number(person.get("score")):
            return f"{where}: 'score' must be a number, got {person.get('score')!r}"
        try:
            arr = np.asarray(person.get("joints"), dtype=np.float64)
        except (TypeError, ValueError):
            arr = np.zeros(0)
        if arr.shape != (J, 3):
            return f"{where}: 'joints' must be {J} [x, y, z] triples"
        if not np.all(np.isfinite(arr)):
            return f"{where}: 'joints' holds a non-finite coordinate"
    return f"frame {f}: 'people' is malformed"


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)

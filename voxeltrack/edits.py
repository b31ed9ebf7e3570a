"""Identity corrections over tracks, as pure functions ``Tracks -> Tracks`` and as JSON-able edit records.

Frame ranges are inclusive at both ends and given in frame numbers (``from_frame=10, to_frame=20`` touches
frames 10 to 20); ``None`` leaves that end open. An edit that would give two people of one frame the same id,
or that would change nothing (an id that does not appear in the range), is refused with ``EditError``.
Unchanged frames are shared between the old and the new tracks, so an edit costs time in proportion to the
frames it touches, not to the session.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from .tracks import FrameTracks, Tracks

# How many conflicting frames an error message lists before it says "and N more".
_LIST_FRAMES = 5
# Track ids and frame numbers an edit may name. Ids are int64 in the tracks, and both travel as JSON numbers
# to browsers, whose integers are exact only below 2^53; 2^31 leaves room for any real session and makes an
# out-of-range value an error here rather than a silent wrap in numpy.
MAX_TRACK_ID = 2**31 - 1
MAX_FRAME = 2**31 - 1


class EditError(ValueError):
    """An edit that cannot be applied; ``str(error)`` is one line fit to show a user."""


# --- the functions --------------------------------------------------------------------------------------


def relabel(
    tracks: Tracks, track_id: int, new_id: int, *, from_frame: int | None = None, to_frame: int | None = None
) -> Tracks:
    """Give the people of track ``track_id`` the id ``new_id`` in frames ``from_frame`` to ``to_frame``."""
    _check_range(from_frame, to_frame)
    _check_ref(track_id)
    _check_id(new_id)
    if track_id == new_id:
        raise EditError(f"relabel: track {track_id} already has id {new_id}")
    where = _describe(from_frame, to_frame)
    hits = _frames_with(tracks, track_id, from_frame, to_frame)
    if not hits:
        raise EditError(f"relabel: track {track_id} does not appear {where}")
    clashes = [tracks.frames[i].frame for i in hits if np.any(tracks.frames[i].ids == new_id)]
    if clashes:
        raise EditError(
            f"relabel {track_id} -> {new_id} would give two people id {new_id} in {_list_frames(clashes)}"
            f" (track {new_id} is already there); swap the two ids instead"
        )
    return _map_ids(tracks, hits, lambda ids: np.where(ids == track_id, new_id, ids))


def swap(tracks: Tracks, id_a: int, id_b: int, *, from_frame: int | None = None, to_frame: int | None = None) -> Tracks:
    """Exchange the ids ``id_a`` and ``id_b`` in frames ``from_frame`` to ``to_frame``."""
    _check_range(from_frame, to_frame)
    _check_id(id_a)
    _check_id(id_b)
    if id_a == id_b:
        raise EditError(f"swap: both ids are {id_a}")
    hits = sorted(
        set(_frames_with(tracks, id_a, from_frame, to_frame)) | set(_frames_with(tracks, id_b, from_frame, to_frame))
    )
    if not hits:
        raise EditError(f"swap: neither track {id_a} nor track {id_b} appears {_describe(from_frame, to_frame)}")
    return _map_ids(tracks, hits, lambda ids: np.where(ids == id_a, id_b, np.where(ids == id_b, id_a, ids)))


def merge(tracks: Tracks, keep_id: int, other_id: int) -> Tracks:
    """Join track ``other_id`` into ``keep_id``: every frame of ``other_id`` takes the id ``keep_id``.

    Refused where both tracks appear in one frame (they are two people there, not one).
    """
    _check_id(keep_id)
    _check_ref(other_id)
    if keep_id == other_id:
        raise EditError(f"merge: cannot merge track {keep_id} with itself")
    other_hits = _frames_with(tracks, other_id, None, None)
    if not other_hits:
        raise EditError(f"merge: track {other_id} does not appear in any frame")
    if not _frames_with(tracks, keep_id, None, None):
        raise EditError(f"merge: track {keep_id} does not appear in any frame; relabel {other_id} instead")
    both = [tracks.frames[i].frame for i in other_hits if np.any(tracks.frames[i].ids == keep_id)]
    if both:
        raise EditError(
            f"merge {other_id} into {keep_id}: both tracks appear in {_list_frames(both)}, so they are two people"
        )
    return _map_ids(tracks, other_hits, lambda ids: np.where(ids == other_id, keep_id, ids))


def split(tracks: Tracks, track_id: int, at_frame: int, *, new_id: int | None = None) -> Tracks:
    """Cut track ``track_id`` at ``at_frame``: its frames from ``at_frame`` on take ``new_id`` (default: one
    more than the largest id of the tracks)."""
    _check_ref(track_id)
    if not -MAX_FRAME <= at_frame <= MAX_FRAME:
        raise EditError(f"split: at_frame must be between {-MAX_FRAME} and {MAX_FRAME}, got {at_frame}")
    new_id = tracks.next_id() if new_id is None else new_id
    _check_id(new_id)
    if new_id == track_id:
        raise EditError(f"split: the new id must differ from {track_id}")
    frames = tracks.frames_of(track_id)
    if frames.size == 0:
        raise EditError(f"split: track {track_id} does not appear in any frame")
    if not np.any(frames >= at_frame):
        raise EditError(f"split: track {track_id} ends at frame {int(frames[-1])}, before frame {at_frame}")
    if not np.any(frames < at_frame):
        raise EditError(
            f"split: track {track_id} starts at frame {int(frames[0])}, so nothing is left before frame"
            f" {at_frame}; relabel it instead"
        )
    return relabel(tracks, track_id, new_id, from_frame=at_frame)


def delete(tracks: Tracks, track_id: int, *, from_frame: int | None = None, to_frame: int | None = None) -> Tracks:
    """Remove the people of track ``track_id`` from frames ``from_frame`` to ``to_frame``."""
    _check_range(from_frame, to_frame)
    _check_ref(track_id)
    hits = _frames_with(tracks, track_id, from_frame, to_frame)
    if not hits:
        raise EditError(f"delete: track {track_id} does not appear {_describe(from_frame, to_frame)}")
    changed = {i: tracks.frames[i].select(tracks.frames[i].ids != track_id) for i in hits}
    return tracks.replace_frames(changed)


# --- the edit records -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class Relabel:
    """``relabel(tracks, track_id, new_id, from_frame=..., to_frame=...)``."""

    track_id: int
    new_id: int
    from_frame: int | None = None
    to_frame: int | None = None
    op: ClassVar[str] = "relabel"

    def apply(self, tracks: Tracks) -> Tracks:
        return relabel(tracks, self.track_id, self.new_id, from_frame=self.from_frame, to_frame=self.to_frame)

    def describe(self) -> str:
        where = _describe(self.from_frame, self.to_frame, whole="in all frames")
        return f"relabel track {self.track_id} as {self.new_id} {where}"


@dataclass(frozen=True)
class Swap:
    """``swap(tracks, id_a, id_b, from_frame=..., to_frame=...)``."""

    id_a: int
    id_b: int
    from_frame: int | None = None
    to_frame: int | None = None
    op: ClassVar[str] = "swap"

    def apply(self, tracks: Tracks) -> Tracks:
        return swap(tracks, self.id_a, self.id_b, from_frame=self.from_frame, to_frame=self.to_frame)

    def describe(self) -> str:
        where = _describe(self.from_frame, self.to_frame, whole="in all frames")
        return f"swap tracks {self.id_a} and {self.id_b} {where}"


@dataclass(frozen=True)
class Merge:
    """``merge(tracks, keep_id, other_id)``."""

    keep_id: int
    other_id: int
    op: ClassVar[str] = "merge"

    def apply(self, tracks: Tracks) -> Tracks:
        return merge(tracks, self.keep_id, self.other_id)

    def describe(self) -> str:
        return f"merge track {self.other_id} into {self.keep_id}"


@dataclass(frozen=True)
class Split:
    """``split(tracks, track_id, at_frame, new_id=...)``; ``new_id=None`` picks one at apply time."""

    track_id: int
    at_frame: int
    new_id: int | None = None
    op: ClassVar[str] = "split"

    def apply(self, tracks: Tracks) -> Tracks:
        return split(tracks, self.track_id, self.at_frame, new_id=self.new_id)

    def describe(self) -> str:
        new = "a new id" if self.new_id is None else f"id {self.new_id}"
        return f"split track {self.track_id} at frame {self.at_frame} into {new}"


@dataclass(frozen=True)
class Delete:
    """``delete(tracks, track_id, from_frame=..., to_frame=...)``."""

    track_id: int
    from_frame: int | None = None
    to_frame: int | None = None
    op: ClassVar[str] = "delete"

    def apply(self, tracks: Tracks) -> Tracks:
        return delete(tracks, self.track_id, from_frame=self.from_frame, to_frame=self.to_frame)

    def describe(self) -> str:
        where = _describe(self.from_frame, self.to_frame, whole="in all frames")
        return f"delete track {self.track_id} {where}"


Edit = Relabel | Swap | Merge | Split | Delete
EDIT_TYPES: dict[str, type[Edit]] = {cls.op: cls for cls in (Relabel, Swap, Merge, Split, Delete)}


def followed_selection(edit: Edit, selected: int | None, tracks: Tracks) -> int | None:
    """The track a view that had ``selected`` selected shows after ``edit`` made ``tracks``: the relabelled
    track's new id, the track a merge kept, none for a track no frame holds any more; otherwise the same."""
    if selected is None:
        return None
    if isinstance(edit, Relabel) and edit.track_id == selected:
        selected = edit.new_id
    elif isinstance(edit, Merge) and edit.other_id == selected:
        selected = edit.keep_id
    return selected if len(tracks.frames_of(selected)) else None


def resolve(edit: Edit, tracks: Tracks) -> Edit:
    """``edit`` with every choice it leaves to apply time made against ``tracks`` (a split's new id), so that
    a journal that records it replays to the same result whatever ids appear later."""
    if isinstance(edit, Split) and edit.new_id is None:
        return dataclasses.replace(edit, new_id=tracks.next_id())
    return edit


def edit_to_json(edit: Edit) -> dict[str, Any]:
    """``{"op": "relabel", "track_id": 3, "new_id": 5, "from_frame": 10, "to_frame": null}`` and so on."""
    return {"op": edit.op, **dataclasses.asdict(edit)}


def edit_from_json(doc: Any) -> Edit:
    """The edit a JSON object describes; a malformed one raises ``EditError`` that says what is wrong."""
    if not isinstance(doc, dict):
        raise EditError(f"an edit must be a JSON object, got {type(doc).__name__}")
    op = doc.get("op")
    if op not in EDIT_TYPES:
        raise EditError(f"unknown edit op {op!r}; valid ops: {', '.join(EDIT_TYPES)}")
    cls = EDIT_TYPES[op]
    fields = {f.name: f for f in dataclasses.fields(cls)}
    extra = sorted(set(doc) - set(fields) - {"op"})
    if extra:
        raise EditError(f"{op}: unknown field(s) {', '.join(extra)}; fields: {', '.join(fields)}")
    values: dict[str, Any] = {}
    for name, f in fields.items():
        optional = f.default is None
        if name not in doc:
            if optional:
                continue
            raise EditError(f"{op}: missing field {name!r}")
        value = doc[name]
        if value is None and optional:
            values[name] = None
        elif isinstance(value, int) and not isinstance(value, bool):
            limit = MAX_FRAME if "frame" in name else MAX_TRACK_ID
            if not -limit <= value <= limit:
                raise EditError(f"{op}: {name!r} must be between {-limit} and {limit}, got {value}")
            values[name] = value
        else:
            raise EditError(f"{op}: {name!r} must be an integer{' or null' if optional else ''}, got {value!r}")
    return cls(**values)


# --- helpers --------------------------------------------------------------------------------------------


def _frames_with(tracks: Tracks, track_id: int, from_frame: int | None, to_frame: int | None) -> list[int]:
    """Indices into ``tracks.frames``, within the range, of the frames where ``track_id`` appears."""
    span = tracks.span(from_frame, to_frame)
    rows = tracks.rows_of(track_id)
    return rows[(rows >= span.start) & (rows < span.stop)].tolist()


def _map_ids(tracks: Tracks, indices: list[int], fn: Callable[[np.ndarray], np.ndarray]) -> Tracks:
    changed: dict[int, FrameTracks] = {}
    for i in indices:
        ft = tracks.frames[i]
        changed[i] = ft.with_ids(fn(ft.ids))
    return tracks.replace_frames(changed)


def _check_range(from_frame: int | None, to_frame: int | None) -> None:
    for name, value in (("from_frame", from_frame), ("to_frame", to_frame)):
        if value is not None and not -MAX_FRAME <= value <= MAX_FRAME:
            raise EditError(f"{name} must be between {-MAX_FRAME} and {MAX_FRAME}, got {value}")
    if from_frame is not None and to_frame is not None and to_frame < from_frame:
        raise EditError(f"empty frame range: from frame {from_frame} to frame {to_frame}")


def _check_ref(*track_ids: int) -> None:
    """Ids that name existing tracks (which may be -1, "not linked"): bounded, so numpy never wraps them."""
    for track_id in track_ids:
        if not -MAX_TRACK_ID <= track_id <= MAX_TRACK_ID:
            raise EditError(f"track ids are between {-MAX_TRACK_ID} and {MAX_TRACK_ID}, got {track_id}")


def _check_id(track_id: int) -> None:
    if track_id < 0:
        raise EditError(f"track ids are non-negative, got {track_id}")
    if track_id > MAX_TRACK_ID:
        raise EditError(f"track ids are at most {MAX_TRACK_ID}, got {track_id}")


def _describe(from_frame: int | None, to_frame: int | None, *, whole: str = "in any frame") -> str:
    if from_frame is None and to_frame is None:
        return whole
    if to_frame is None:
        return f"from frame {from_frame} on"
    if from_frame is None:
        return f"up to frame {to_frame}"
    if from_frame == to_frame:
        return f"in frame {from_frame}"
    return f"in frames {from_frame} to {to_frame}"


def _list_frames(frames: list[int]) -> str:
    shown = ", ".join(str(f) for f in frames[:_LIST_FRAMES])
    more = f" and {len(frames) - _LIST_FRAMES} more" if len(frames) > _LIST_FRAMES else ""
    return f"frame{'s' if len(frames) > 1 else ''} {shown}{more}"

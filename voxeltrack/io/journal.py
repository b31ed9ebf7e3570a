"""The edit journal of a session: an append-only log of identity corrections, with undo and redo.

SESSION/edits.jsonl holds one JSON object per line::

    {"seq": 0, "op": "edit", "edit": {"op": "swap", "id_a": 1, "id_b": 2, ...}, "time": "2026-...Z"}
    {"seq": 1, "op": "undo", "edit": {...the edit it undoes...}, "time": "..."}
    {"seq": 2, "op": "redo", "edit": {...the edit it redoes...}, "time": "..."}

``seq`` counts lines from 0. The corrected tracks are the tracker's output with the effective edits applied
in order: replaying the lines keeps a stack of applied edits (``edit`` pushes and clears the redo stack,
``undo`` moves the top to the redo stack, ``redo`` moves it back), so the result depends on nothing but the
base tracks and the file. A split's new id is fixed when it is journaled (``edits.resolve``).

Durability: each line is written with one ``write`` and fsync'd before the call returns. Only lines that end
in a newline count; a torn last line (a crash mid-write) is ignored on read and cut off by the next write.
Writers take an exclusive ``flock`` and re-read the file if another process has appended since, so two
processes editing one session do not interleave lines.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import threading
from collections.abc import Iterator
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from ..edits import Edit, EditError, edit_from_json, edit_to_json, resolve
from ..errors import VoxelTrackError
from ..tracks import Tracks
from .atomic import fsync_dir

JOURNAL_NAME = "edits.jsonl"
OPS = ("edit", "undo", "redo")


@dataclass(frozen=True)
class JournalEntry:
    """One line of the journal. ``edit`` is the edit made, undone or redone; ``time`` ISO 8601, UTC."""

    seq: int
    op: str
    edit: Edit
    time: str

    def to_json(self) -> dict[str, Any]:
        return {"seq": self.seq, "op": self.op, "edit": edit_to_json(self.edit), "time": self.time}


@dataclass(frozen=True)
class HistoryItem:
    """An edit as a UI lists it: ``seq`` of the line that made it; ``undone`` when it is on the redo stack."""

    seq: int
    edit: Edit
    time: str
    undone: bool

    @property
    def description(self) -> str:
        return self.edit.describe()


class Journal:
    """The journal at ``path``. ``base`` (the tracker's output) is needed to append, so that an edit is
    checked against the current tracks before it is written: a refused edit is never journaled."""

    def __init__(self, path: str | Path, *, base: Tracks | None = None) -> None:
        self.path = Path(path)
        self.base = base
        self._entries: list[JournalEntry] = []
        self._done: list[JournalEntry] = []  # the applied edits' "edit" lines, oldest first
        self._undone: list[JournalEntry] = []  # the redo stack, next redo last
        self._states: list[Tracks] = []  # base, then the tracks after each applied edit (with base only)
        self._end = 0  # bytes of the file that hold complete, valid lines
        self._stamp: tuple[int, int] | None = None  # (size, mtime_ns) when last read or written
        self._lock = threading.RLock()
        self._load()

    @classmethod
    def for_session(cls, session_dir: str | Path, *, base: Tracks | None = None) -> Journal:
        return cls(Path(session_dir) / JOURNAL_NAME, base=base)

    # --- reading ----------------------------------------------------------------------------------------

    def entries(self) -> tuple[JournalEntry, ...]:
        """Every valid line, in order (re-read from the file)."""
        with self._lock:
            self._load()
            return tuple(self._entries)

    def apply(self, base_tracks: Tracks) -> Tracks:
        """``base_tracks`` with the journal's effective edits applied in order (re-read from the file)."""
        with self._lock:
            self._load()
            done = list(self._done)
        tracks = base_tracks
        for entry in done:
            tracks = self._replay(entry, tracks)
        return tracks

    def history(self) -> tuple[HistoryItem, ...]:
        """The applied edits (oldest first), then the undone ones that redo would bring back, in the order
        they were made; edits dropped from the redo stack by a later edit are not listed."""
        with self._lock:
            self._load()
            done = [HistoryItem(e.seq, e.edit, e.time, False) for e in self._done]
            undone = [HistoryItem(e.seq, e.edit, e.time, True) for e in reversed(self._undone)]
        return tuple(done + undone)

    @property
    def can_undo(self) -> bool:
        self._load()
        return bool(self._done)

    @property
    def can_redo(self) -> bool:
        self._load()
        return bool(self._undone)

    @property
    def current(self) -> Tracks:
        """The corrected tracks (needs ``base``)."""
        with self._lock:
            self._load()
            return self._current()

    # --- writing ----------------------------------------------------------------------------------------

    def append(self, edit: Edit) -> Tracks:
        """Check ``edit`` against the current tracks, journal it, and return the corrected tracks.

        Raises ``EditError`` (and writes nothing) when the edit does not apply.
        """
        with self._locked() as fd:
            current = self._current()
            edit = resolve(edit, current)
            tracks = edit.apply(current)  # EditError here: nothing written
            entry = self._write(fd, "edit", edit)
            self._done.append(entry)
            self._undone.clear()
            self._states.append(tracks)
            return tracks

    def undo(self) -> Tracks:
        """Undo the last applied edit; returns the corrected tracks."""
        with self._locked() as fd:
            if not self._done:
                raise EditError("nothing to undo")
            self._current()
            top = self._done[-1]
            self._write(fd, "undo", top.edit)
            self._undone.append(self._done.pop())
            self._states.pop()
            return self._states[-1]

    def redo(self) -> Tracks:
        """Redo the last undone edit; returns the corrected tracks."""
        with self._locked() as fd:
            if not self._undone:
                raise EditError("nothing to redo")
            tracks = self._replay(self._undone[-1], self._current())
            self._write(fd, "redo", self._undone[-1].edit)
            self._done.append(self._undone.pop())
            self._states.append(tracks)
            return tracks

    # --- internals --------------------------------------------------------------------------------------

    def _current(self) -> Tracks:
        if self.base is None:
            raise ValueError(f"{self.path}: the journal needs the base tracks (Journal(path, base=...)) to edit")
        while len(self._states) <= len(self._done):  # replay what is not cached yet
            if not self._states:
                self._states.append(self.base)
                continue
            self._states.append(self._replay(self._done[len(self._states) - 1], self._states[-1]))
        return self._states[-1]

    def _replay(self, entry: JournalEntry, tracks: Tracks) -> Tracks:
        try:
            return entry.edit.apply(tracks)
        except EditError as e:
            raise VoxelTrackError(
                self.path,
                f"line {entry.seq + 1} ({entry.edit.describe()}) does not apply to these tracks: {e}",
            ) from None

    @contextlib.contextmanager
    def _locked(self) -> Iterator[int]:
        """The file open for writing, under an exclusive lock (other processes) and the journal's own lock
        (other threads), with the in-memory state brought up to date."""
        if self.base is None:
            raise ValueError(f"{self.path}: the journal needs the base tracks (Journal(path, base=...)) to edit")
        with self._lock:
            created = not self.path.exists()
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                if created:
                    fsync_dir(self.path.parent)  # the new file's name must survive a crash too
                fcntl.flock(fd, fcntl.LOCK_EX)
                self._load(fd)
                yield fd
            finally:
                os.close(fd)  # releases the flock

    def _write(self, fd: int, op: str, edit: Edit) -> JournalEntry:
        entry = JournalEntry(len(self._entries), op, edit, _now())
        line = (json.dumps(entry.to_json(), separators=(",", ":")) + "\n").encode()
        if os.fstat(fd).st_size != self._end:
            os.ftruncate(fd, self._end)  # drop a torn last line
        written = os.pwrite(fd, line, self._end)
        if written != len(line):  # a full disk: take the partial line back out
            os.ftruncate(fd, self._end)
            raise OSError(f"{self.path}: short write ({written} of {len(line)} bytes)")
        os.fsync(fd)
        self._end += len(line)
        self._entries.append(entry)
        st = os.fstat(fd)
        self._stamp = (st.st_size, st.st_mtime_ns)
        return entry

    def _load(self, fd: int | None = None) -> None:
        """Re-read the file if it changed since it was last read or written."""
        with self._lock:
            self._reload(fd)

    def _reload(self, fd: int | None) -> None:
        try:
            st = os.fstat(fd) if fd is not None else os.stat(self.path)
        except FileNotFoundError:
            st = None
        stamp = None if st is None else (st.st_size, st.st_mtime_ns)
        if stamp == self._stamp:
            return
        data = b""
        if st is not None:
            if fd is not None:
                data = os.pread(fd, st.st_size, 0)
            else:
                with open(self.path, "rb") as f:
                    data = f.read()
        entries, end = _parse(data, self.path)
        done: list[JournalEntry] = []
        undone: list[JournalEntry] = []
        for e in entries:
            if e.op == "edit":
                done.append(e)
                undone.clear()
                continue
            stack_from, stack_to = (done, undone) if e.op == "undo" else (undone, done)
            if not stack_from or stack_from[-1].edit != e.edit:
                raise VoxelTrackError(self.path, f"line {e.seq + 1}: {e.op} of an edit that cannot be {e.op}ne")
            stack_to.append(stack_from.pop())
        keep = 0  # cached states stay valid for the common prefix of applied edits
        while keep < min(len(done), len(self._done)) and done[keep] == self._done[keep]:
            keep += 1
        self._entries, self._done, self._undone, self._end, self._stamp = entries, done, undone, end, stamp
        self._states = self._states[: keep + 1]


def _parse(data: bytes, path: Path) -> tuple[list[JournalEntry], int]:
    """The valid lines of ``data`` and the byte length they span; a damaged last line is a torn write."""
    entries: list[JournalEntry] = []
    end = 0
    lines = data.split(b"\n")
    complete = lines[:-1]  # the piece after the last newline is never complete
    for n, raw in enumerate(complete):
        try:
            doc = json.loads(raw)
        except (ValueError, UnicodeDecodeError) as e:
            if n == len(complete) - 1 and not lines[-1]:
                break  # the last line, damaged by a crash before its fsync: ignore it like a torn one
            raise VoxelTrackError(path, f"line {n + 1} is damaged ({e})") from None
        try:
            entry = _entry_from_json(doc, len(entries))
        except ValueError as e:
            # Whole JSON that is not a valid entry (an id out of range, an unknown op) is no torn write: it
            # was written so, and replaying around it would silently give other tracks.
            raise VoxelTrackError(path, f"line {n + 1} is not a valid entry ({' '.join(str(e).split())})") from None
        entries.append(entry)
        end += len(raw) + 1
    return entries, end


def _entry_from_json(doc: Any, seq: int) -> JournalEntry:
    if not isinstance(doc, dict):
        raise ValueError("not a JSON object")
    if doc.get("seq") != seq:
        raise ValueError(f"seq must be {seq}, got {doc.get('seq')!r}")
    if doc.get("op") not in OPS:
        raise ValueError(f"op must be one of {', '.join(OPS)}, got {doc.get('op')!r}")
    return JournalEntry(seq, doc["op"], edit_from_json(doc.get("edit")), str(doc.get("time", "")))


def _now() -> str:
    return datetime.now(UTC).isoformat(timespec="milliseconds").replace("+00:00", "Z")

"""The corrected tracks of a session: the run's tracks.json with the edit journal applied, and the edits.

Both the API and the 3D scene edit through here, so an edit made in one shows in the other, and both go
through the same library functions (``voxeltrack.edits``) and the same journal (``voxeltrack.io.journal``,
SESSION/edits.jsonl). One ``Journal`` is kept per session and results, so the corrected tracks after each
edit stay cached between requests; a new run (new tracks.json) starts a new one.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

from voxeltrack.edits import Edit
from voxeltrack.io.journal import HistoryItem, Journal
from voxeltrack.tracks import Tracks

from .errors import NotFound
from .workspace import Workspace


@dataclass(frozen=True)
class _Open:
    stamp: tuple[int, ...]  # of the run's tracks.json the journal was opened over
    journal: Journal


class Corrections:
    """Reads and edits the corrected tracks of the sessions of a workspace; safe to share between threads."""

    def __init__(self, workspace: Workspace) -> None:
        self.workspace = workspace
        self._lock = threading.Lock()
        self._open: dict[str, _Open] = {}

    def journal(self, name: str) -> Journal:
        """The journal of session ``name`` over its current results (NotFound before the first run)."""
        if not self.workspace.has_results(name):
            raise NotFound(f"session {name!r} has no results yet: start a run first")
        stamp = _stamp(self.workspace.tracks_file(name))
        with self._lock:
            hit = self._open.get(name)
        if hit is not None and hit.stamp == stamp:
            return hit.journal
        base = self.workspace.results(name).tracks()
        journal = Journal(self.workspace.journal_file(name), base=base)
        with self._lock:
            self._open[name] = _Open(stamp, journal)
        return journal

    def tracks(self, name: str) -> Tracks:
        """The corrected tracks: the run's tracks with every edit in force applied."""
        return self.journal(name).current

    def edit(self, name: str, edit: Edit) -> Tracks:
        """Apply one edit and journal it; EditError (nothing journaled) when it cannot be applied."""
        return self.journal(name).append(edit)

    def undo(self, name: str) -> Tracks:
        return self.journal(name).undo()

    def redo(self, name: str) -> Tracks:
        return self.journal(name).redo()

    def history(self, name: str) -> tuple[HistoryItem, ...]:
        return self.journal(name).history()

    def forget(self, name: str) -> None:
        with self._lock:
            self._open.pop(name, None)


def _stamp(path) -> tuple[int, int, int]:
    # mtime alone is too coarse (the kernel's clock ticks every few ms); size and inode tell a new file too.
    try:
        st = path.stat()
    except FileNotFoundError:
        return (-1, -1, -1)
    return (st.st_mtime_ns, st.st_size, st.st_ino)

"""The sessions folder: one folder per session, and where the app keeps its own files inside each.

```
SESSIONS/
  .incoming/<token>/            uploads being unpacked and checked (renamed into place when good)
  <name>/                       a session folder (CONTRACT.md section 1), as uploaded
    .job.json                   the run's state (jobs.py)
    results/                    what the pipeline wrote: tracks.json and the results store
    edits.jsonl                 the journal of identity corrections over results/tracks.json (kept outside
                                results/, which a run replaces as a whole)
    review.json                 the review queue's applied and dismissed flags (reviews.py)
    edits-archive/              journals (and review states) of earlier results, kept when a new run replaced them
```

Loaded sessions and results are cached by the modification time of what they were read from, so that
scrubbing frames never re-parses a calibration or reopens a store.
"""

from __future__ import annotations

import os
import secrets
import shutil
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from voxeltrack.errors import VoxelTrackError

from .errors import Conflict, NotFound
from .uploads import SessionLimits, UploadError, check_no_app_files, check_session_name, session_root

INCOMING = ".incoming"
RESULTS = "results"
JOB_FILE = ".job.json"
JOURNAL = "edits.jsonl"


@dataclass(frozen=True)
class _Cached:
    stamp: tuple[int, ...]
    value: Any


class Workspace:
    """Paths and cached contents of the sessions under ``root``. Safe to share between threads."""

    def __init__(self, root: Path) -> None:
        self.root = Path(root).resolve()
        self.root.mkdir(parents=True, exist_ok=True)
        self.incoming = self.root / INCOMING
        # Leftovers of uploads that a crash interrupted: nothing else writes here.
        shutil.rmtree(self.incoming, ignore_errors=True)
        self.incoming.mkdir()
        self._lock = threading.Lock()
        self._sessions: dict[str, _Cached] = {}
        self._results: dict[str, _Cached] = {}

    # --- paths ---------------------------------------------------------------------------------------

    def names(self) -> list[str]:
        """The sessions, sorted by name."""
        return sorted(
            p.name for p in self.root.iterdir() if p.is_dir() and not p.name.startswith(".") and _is_name(p.name)
        )

    def path(self, name: str) -> Path:
        """The folder of session ``name``; NotFound when there is none."""
        if not _is_name(name):
            raise NotFound(f"no session {name!r}")
        path = self.root / name
        if not path.is_dir():
            raise NotFound(f"no session {name!r}")
        return path

    def results_dir(self, name: str) -> Path:
        return self.path(name) / RESULTS

    def job_file(self, name: str) -> Path:
        return self.path(name) / JOB_FILE

    def journal_file(self, name: str) -> Path:
        return self.path(name) / JOURNAL

    def tracks_file(self, name: str) -> Path:
        return self.results_dir(name) / "tracks.json"

    # --- contents ------------------------------------------------------------------------------------

    def session(self, name: str):
        """The loaded ``voxeltrack.io.session.Session`` (VoxelTrackError when it does not load)."""
        from voxeltrack.io.session import load_session

        path = self.path(name)
        stamp = _stamp(path, _calibration_of(path), path / "session.json", path / "detections")
        return self._cached(self._sessions, name, stamp, lambda: load_session(path))

    def has_results(self, name: str) -> bool:
        return self.tracks_file(name).is_file()

    def results(self, name: str):
        """The results store of the session's last finished run (``voxeltrack.io.results.ResultsReader``)."""
        from voxeltrack.io.results import open_results

        if not self.has_results(name):
            raise NotFound(f"session {name!r} has no results yet: start a run first")
        results = self.results_dir(name)
        stamp = _stamp(results, results / "tracks.json")
        return self._cached(self._results, name, stamp, lambda: open_results(results))

    def _cached(self, cache: dict[str, _Cached], name: str, stamp: tuple[int, ...], load):
        with self._lock:
            hit = cache.get(name)
        if hit is not None and hit.stamp == stamp:
            return hit.value
        value = load()
        with self._lock:
            cache[name] = _Cached(stamp, value)
        return value

    def public(self, message: str) -> str:
        """``message`` fit to send to a client: paths inside the sessions folder named from it (``demo/...``),
        so that the server's own folders never show."""
        return public_message(message, self.root)

    def forget(self, name: str) -> None:
        with self._lock:
            self._sessions.pop(name, None)
            self._results.pop(name, None)

    # --- adding and removing -------------------------------------------------------------------------

    def new_upload_dir(self) -> Path:
        """A fresh, empty folder inside the sessions folder for one upload to be unpacked into."""
        self.incoming.mkdir(exist_ok=True)
        path = self.incoming / secrets.token_hex(8)
        path.mkdir()
        return path

    def used_bytes(self) -> int:
        """What the sessions folder holds on disk now, uploads in progress included (bytes)."""
        total = 0
        stack = [self.root]
        while stack:
            with os.scandir(stack.pop()) as entries:
                for entry in entries:
                    try:
                        if entry.is_dir(follow_symlinks=False):
                            stack.append(Path(entry.path))
                        elif entry.is_file(follow_symlinks=False):
                            total += entry.stat(follow_symlinks=False).st_size
                    except FileNotFoundError:  # removed while counting
                        continue
        return total

    def install(self, tree: Path, name: str, *, limits: SessionLimits) -> Path:
        """Check the unpacked upload ``tree`` is a session and move it into place as ``name``.

        A session that does not load is refused with load_session's one-line message, naming the file by its
        place in the session (``name/calibration.json: ...``) rather than by the temporary folder. Any
        calibration format ``load_session`` reads is accepted.
        """
        from voxeltrack.io.session import load_session

        check_session_name(name)
        root = session_root(tree)
        check_no_app_files(root, name)
        try:
            session = load_session(root)
        except VoxelTrackError as e:
            raise UploadError(_renamed(str(e), root, name), status=422) from None
        limits.check(session, name)
        target = self.root / name
        with self._lock:
            if target.exists():
                raise Conflict(f"a session named {name!r} already exists: delete it first or choose another name")
            root.rename(target)
        self.forget(name)
        return target

    def delete(self, name: str) -> None:
        path = self.path(name)
        # Rename first so that the name is free at once and no reader sees a half-deleted session.
        doomed = self.incoming / f"deleted-{name}-{secrets.token_hex(4)}"
        self.incoming.mkdir(exist_ok=True)
        path.rename(doomed)
        self.forget(name)
        shutil.rmtree(doomed, ignore_errors=True)


def _is_name(name: str) -> bool:
    try:
        check_session_name(name)
    except UploadError:
        return False
    return True


def _calibration_of(path: Path) -> Path:
    from voxeltrack.io.session import find_calibration

    try:
        return find_calibration(path) or path / "calibration.json"
    except VoxelTrackError:
        return path / "calibration.json"


def _stamp(*paths: Path) -> tuple[int, ...]:
    """What tells that a file or folder changed: mtime, and the inode for one replaced by a rename."""
    out: list[int] = []
    for p in paths:
        try:
            st = p.stat()
            out += [st.st_mtime_ns, st.st_ino]
        except FileNotFoundError:
            out += [-1, -1]
    return tuple(out)


def public_message(message: str, root: Path) -> str:
    """``message`` with the sessions folder ``root`` taken out of the paths it names."""
    for prefix in {str(root), str(root.resolve())}:
        message = message.replace(prefix + "/", "").replace(prefix, ".")
    return message


def _renamed(message: str, root: Path, name: str) -> str:
    """A loader message with the temporary upload folder replaced by the session's name."""
    for prefix in (str(root.resolve()), str(root)):
        message = message.replace(prefix, name)
    return message

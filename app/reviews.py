"""The review queue of each session, kept up to date with its corrected tracks, and what was done with it.

One ``ReviewQueue`` is cached per session and run; an edit (from the API, the scene or the review panel)
changes the corrected tracks, and the next read recomputes only the frames the edit touched
(``ReviewQueue.update``). The run's doubtful links are read from its store once per run. Applying a flag's
fix goes through ``Corrections`` (the same journal as every edit); applied and dismissed flags are kept in
SESSION/review.json (``voxeltrack.io.reviews``), so they survive a restart.
"""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass
from typing import Any

from voxeltrack.edits import edit_from_json
from voxeltrack.io.reviews import REVIEW_NAME, ReviewState, read_state, results_queue, review_log, write_state
from voxeltrack.review import Flag, ReviewQueue

from .corrections import Corrections
from .errors import Conflict, NotFound
from .workspace import Workspace

log = logging.getLogger("voxeltrack.app")


@dataclass(frozen=True)
class _Cached:
    results: Any  # the ResultsReader the queue was built over (a new run makes a new one)
    queue: ReviewQueue


class Reviews:
    """Review queues of a workspace's sessions; safe to share between threads."""

    def __init__(self, workspace: Workspace, corrections: Corrections) -> None:
        self.workspace = workspace
        self.corrections = corrections
        self._lock = threading.Lock()
        self._cache: dict[str, _Cached] = {}
        self._building: dict[str, threading.Lock] = {}  # one computation per session at a time

    def queue(self, name: str) -> ReviewQueue:
        """The queue of the session's corrected tracks as they are now."""
        results = self.workspace.results(name)
        tracks = self.corrections.tracks(name)
        with self._lock:
            building = self._building.setdefault(name, threading.Lock())
        with building:  # a second caller waits for the first one's result instead of computing it again
            with self._lock:
                hit = self._cache.get(name)
            if hit is not None and hit.results is results:
                queue = hit.queue if hit.queue.tracks is tracks else hit.queue.update(tracks)
            else:
                queue = results_queue(results, tracks, raw=self.corrections.journal(name).base)
            with self._lock:
                self._cache[name] = _Cached(results, queue)
        return queue

    def warm(self, name: str) -> None:
        """Compute the session's queue in the background (at start, after a run or an edit), so that the
        review panel opens on a ready queue."""

        def work() -> None:
            try:
                self.queue(name)
            except Exception as e:  # a session without results or a damaged one: the request will say why
                log.debug("review queue of %s not warmed: %s", name, e)

        threading.Thread(target=work, daemon=True, name=f"review-{name}").start()

    def state(self, name: str) -> ReviewState:
        return read_state(self.workspace.path(name) / REVIEW_NAME)

    def listing(self, name: str) -> list[dict[str, Any]]:
        """Every flag of the queue, most severe first, with its status."""
        queue = self.queue(name)
        state = self.state(name)
        history = self.corrections.history(name)
        return [{**f.to_json(), "status": state.status(f.id, history)} for f in queue.flags]

    def flag(self, name: str, flag_id: str) -> Flag:
        for f in self.queue(name).flags:
            if f.id == flag_id:
                return f
        raise NotFound(f"session {name!r} has no flag {flag_id!r} in its queue (an edit may have resolved it)")

    def apply(self, name: str, flag_id: str) -> None:
        """Apply the flag's suggested edit through the journal (EditError, nothing recorded, if it is refused)."""
        flag = self.flag(name, flag_id)
        if flag.suggestion is None:
            raise Conflict(f"flag {flag_id!r} suggests no edit ({flag.kind}): look, fix by hand or dismiss it")
        self.corrections.edit(name, edit_from_json(flag.suggestion))
        seq = max(h.seq for h in self.corrections.history(name) if not h.undone)
        self._write(name, self.state(name).with_entry(flag, "applied", edit_seq=seq))

    def dismiss(self, name: str, flag_id: str) -> None:
        flag = self.flag(name, flag_id)
        self._write(name, self.state(name).with_entry(flag, "dismissed"))

    def reopen(self, name: str, flag_id: str) -> None:
        state = self.state(name)
        if flag_id not in state.entries:
            raise NotFound(f"flag {flag_id!r} of session {name!r} was neither applied nor dismissed")
        self._write(name, state.without(flag_id))

    def log(self, name: str) -> dict[str, Any]:
        """The review log an export carries."""
        return review_log(self.queue(name).flags, self.state(name), self.corrections.history(name))

    def forget(self, name: str) -> None:
        with self._lock:
            self._cache.pop(name, None)

    def _write(self, name: str, state: ReviewState) -> None:
        with self._lock:
            write_state(self.workspace.path(name) / REVIEW_NAME, state)

"""The review queue of a results folder, the session's review state (SESSION/review.json) and its log.

review.json records what the analyst did with flags, by flag id (``review.Flag.id``)::

    {"format": "voxeltrack.review/1",
     "flags": {"identity:3-5:120": {"status": "applied", "edit_seq": 4, "time": "2026-...Z",
                                    "kind": "identity", "first_frame": 120, "last_frame": 124,
                                    "tracks": [3, 5], "suggestion": {...}}}}

``status`` is "applied" (its suggested edit went into the journal as line ``edit_seq``) or "dismissed". An
applied flag counts as applied only while that edit is in force: after an undo it is open again. The file
is replaced atomically on every change, so a crash leaves the previous state whole.

The review log an export carries lists every flag of the current queue with its status, then the applied and
dismissed flags the queue no longer holds (an applied fix usually makes its flag go away).
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from ..errors import VoxelTrackError
from ..review import Flag, LinkRisk, ReviewConfig, ReviewQueue, build_queue, link_risks, space_bounds
from ..tracks import Tracks
from .atomic import atomic_file
from .journal import HistoryItem
from .results import ResultsReader

FORMAT = "voxeltrack.review/1"
LOG_FORMAT = "voxeltrack.review-log/1"
REVIEW_NAME = "review.json"
STATUSES = ("applied", "dismissed")


def run_link_risks(results: ResultsReader, config: ReviewConfig | None = None) -> list[LinkRisk]:
    """The doubtful links of a run, read from its store's per-frame linking decisions."""
    return link_risks((results.linking(int(f)) for f in results.frame_numbers), config)


def results_queue(
    results: ResultsReader,
    tracks: Tracks | None = None,
    *,
    config: ReviewConfig | None = None,
    risks: list[LinkRisk] | None = None,
    raw: Tracks | None = None,
) -> ReviewQueue:
    """The queue of ``tracks`` (default: the run's own) over a results folder: its frame rate, its capture
    space's edges, its tracker's links (``risks``, when already read). ``raw``: the run's tracks.json when
    already read."""
    meta = results.meta
    raw = results.tracks() if raw is None else raw
    space = meta.space
    return build_queue(
        raw if tracks is None else tracks,
        config=config,
        fps=meta.frame_rate or 25.0,
        bounds=space_bounds(space.center, space.size, space.R_world_space),
        links=run_link_risks(results, config) if risks is None else risks,
        raw_tracks=raw,
    )


@dataclass(frozen=True)
class ReviewState:
    """The contents of review.json: flag id -> its record (status, edit_seq, time, and the flag as it was)."""

    entries: dict[str, dict[str, Any]]

    def status(self, flag_id: str, history: Iterable[HistoryItem] = ()) -> str:
        """ "open", "applied" or "dismissed"; an applied flag whose edit is not in force is open."""
        entry = self.entries.get(flag_id)
        if entry is None:
            return "open"
        if entry["status"] == "applied":
            in_force = {h.seq for h in history if not h.undone}
            return "applied" if entry.get("edit_seq") in in_force else "open"
        return str(entry["status"])

    def with_entry(self, flag: Flag, status: str, *, edit_seq: int | None = None) -> ReviewState:
        if status not in STATUSES:
            raise ValueError(f"review status must be one of {', '.join(STATUSES)}, got {status!r}")
        record = {
            "status": status,
            "edit_seq": edit_seq,
            "time": datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%S.%fZ"),
            **{k: v for k, v in flag.to_json().items() if k not in ("id", "severity", "reason")},
        }
        return ReviewState({**self.entries, flag.id: record})

    def without(self, flag_id: str) -> ReviewState:
        return ReviewState({k: v for k, v in self.entries.items() if k != flag_id})


def read_state(path: str | Path) -> ReviewState:
    """review.json (an empty state when the file does not exist); a damaged one raises VoxelTrackError."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        return ReviewState({})
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise VoxelTrackError(path, f"not valid JSON ({e})") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise VoxelTrackError(path, f"format must be {FORMAT!r}")
    flags = doc.get("flags")
    if not isinstance(flags, dict):
        raise VoxelTrackError(path, "'flags' must be an object of flag id -> record")
    for flag_id, entry in flags.items():
        if not isinstance(entry, dict) or entry.get("status") not in STATUSES:
            raise VoxelTrackError(path, f"flag {flag_id!r}: 'status' must be one of {', '.join(STATUSES)}")
    return ReviewState(dict(flags))


def write_state(path: str | Path, state: ReviewState) -> None:
    with atomic_file(path, "w") as f:
        json.dump({"format": FORMAT, "flags": state.entries}, f, indent=1)
        f.write("\n")


def review_log(flags: Iterable[Flag], state: ReviewState, history: Iterable[HistoryItem] = ()) -> dict[str, Any]:
    """The review log of an export: each flag with its status ("applied", "dismissed" or "open")."""
    history = tuple(history)
    rows = []
    seen = set()
    for flag in flags:
        seen.add(flag.id)
        rows.append({**flag.to_json(), "status": state.status(flag.id, history)})
    for flag_id, entry in sorted(state.entries.items()):
        status = state.status(flag_id, history)
        if flag_id not in seen and status != "open":  # an undone fix whose flag is gone says nothing
            rows.append({"id": flag_id, **{k: v for k, v in entry.items() if k != "status"}, "status": status})
    counts = {s: sum(r["status"] == s for r in rows) for s in ("applied", "dismissed", "open")}
    return {"format": LOG_FORMAT, "counts": counts, "flags": rows}

"""The review queue: the moments of a run most likely to be wrong, each with the fix it suggests.

Computed from the run's own records, never from ground truth: the (corrected) tracks, and the tracker's
linking decisions (``tracking.Links.to_json()`` as the results store holds them). World mm, frames in the
session's numbering (as tracks.json), times from the frame rate. Each ``Flag`` has a kind, a frame range,
the tracks involved (their corrected ids), a severity in [0, 1] and a suggested edit of ``voxeltrack.edits``
(None where nothing automatic fits):

- ``identity``: two tracks whose assignment at a frame is hardly better, or worse, than the swapped one. Each
  track's pose is carried forward by its own centroid velocity; the margin is (swapped - chosen) of the sum
  of mean-joint distances to the predictions, mm. A link where the tracker's appearance cost preferred the
  swap but location decided is flagged too. Suggests ``swap`` from the frame.
- ``fragment``: a track ends and another starts close by within a short gap, away from the space's edges
  (where people really leave). Suggests ``merge``.
- ``ghost``: a short or low-score track. Suggests ``delete``. ``duplicate``: two tracks whose poses overlap in
  the same frames. Suggests ``delete`` of the weaker one over those frames.
- ``anomaly``: a bone far from the track's own median length, a left/right flip, or a jump faster than a
  person moves. Suggests nothing: a person must look.

The findings themselves are in ``review_findings.py``. Per-frame findings (identity, duplicate) need only the
frames within ``lookback_s`` before a frame; per-track findings need the whole track. ``ReviewQueue.update``
therefore recomputes, after an edit, the frames it touched (and those whose prediction uses them) and the
tracks present in them, and keeps everything else.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from .review_findings import Finding, frame_findings, track_findings
from .skeleton import ROOT
from .tracks import Tracks

KINDS = ("identity", "fragment", "ghost", "duplicate", "anomaly")


@dataclass(frozen=True)
class ReviewConfig:
    """Thresholds of the queue. Distances mm, speeds mm/s, durations s; defaults measured with
    ``voxeltrack bench review`` (docs/review.md). ``swap_margin_mm``: flag a pair whose swapped assignment is
    less than this much worse than the chosen one. ``appearance_margin``: flag a link whose appearance cost
    preferred the swap by more than this (cosine distance, summed over the pair) while location decided.
    ``fragment_gap_s`` / ``fragment_mm`` / ``walk_speed_mm_s``: a start within this gap and within
    ``fragment_mm + walk_speed * gap`` of an end is its continuation. ``edge_mm``: ends and starts this close
    to the space's floor edges are people leaving and entering. ``ghost_s`` / ``ghost_score``: shorter or
    weaker tracks are ghosts. ``duplicate_mm``: two poses of one frame closer than this (mean joint) are one
    person. ``bone_ratio`` / ``bone_mm``: a bone outside [1 / r, r] times its track's median length and
    farther from it than ``bone_mm`` and six robust deviations of the track's own lengths. ``max_speed_mm_s``: faster
    centroid motion is a jump. ``lookback_s``: a track lost this long is still compared with the poses of
    a frame (another track may have taken its person). ``build_mm`` / ``build_window_s``: a track that
    resumes after a gap with bones this much off (median over the window either side) took up someone else.
    ``join_frames``: findings of one kind and tracks
    this close in time are one flag.
    """

    swap_margin_mm: float = 60.0
    appearance_margin: float = 0.3
    fragment_gap_s: float = 2.0
    fragment_mm: float = 500.0
    walk_speed_mm_s: float = 1500.0
    edge_mm: float = 500.0
    ghost_s: float = 0.4
    ghost_score: float = 0.35
    duplicate_mm: float = 150.0
    bone_ratio: float = 1.35
    bone_mm: float = 80.0
    max_speed_mm_s: float = 5000.0
    join_frames: int = 5
    lookback_s: float = 0.5
    build_mm: float = 20.0
    build_window_s: float = 0.5

    def __post_init__(self) -> None:
        for name in ("fragment_gap_s", "fragment_mm", "walk_speed_mm_s", "duplicate_mm", "max_speed_mm_s"):
            if getattr(self, name) <= 0:
                raise ValueError(f"ReviewConfig.{name} must be > 0, got {getattr(self, name)}")
        if self.bone_ratio <= 1:
            raise ValueError(f"ReviewConfig.bone_ratio must be > 1, got {self.bone_ratio}")
        if self.join_frames < 0:
            raise ValueError(f"ReviewConfig.join_frames must be >= 0, got {self.join_frames}")


@dataclass(frozen=True)
class Flag:
    """One moment to review. ``id`` is stable while its kind, tracks and first frame stay the same, so a
    dismissal outlives recomputation. ``suggestion``: an edit as ``edits.edit_to_json`` writes it, or None."""

    id: str
    kind: str
    first_frame: int
    last_frame: int
    tracks: tuple[int, ...]
    severity: float
    suggestion: dict[str, Any] | None
    reason: str

    def to_json(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "kind": self.kind,
            "first_frame": self.first_frame,
            "last_frame": self.last_frame,
            "tracks": list(self.tracks),
            "severity": round(self.severity, 3),
            "suggestion": self.suggestion,
            "reason": self.reason,
        }


@dataclass(frozen=True)
class LinkRisk:
    """A linking decision the tracker's own costs call doubtful: at ``frame``, tracks ``track_a`` and
    ``track_b`` (the tracker's ids) were matched while appearance preferred them the other way round by
    ``appearance_margin`` (summed cosine distance) and the total cost margin was ``cost_margin``."""

    frame: int
    track_a: int
    track_b: int
    appearance_margin: float
    cost_margin: float


def link_risks(linking: Iterable[Mapping[str, Any]], config: ReviewConfig | None = None) -> list[LinkRisk]:
    """The doubtful links of a run, from each frame's ``Links.to_json()`` (frames without costs are skipped)."""
    config = config or ReviewConfig()
    out: list[LinkRisk] = []
    for doc in linking:
        matched = doc.get("matched") or []
        app, cost, rows = doc.get("appearance_cost"), doc.get("cost"), doc.get("track_ids")
        if len(matched) < 2 or app is None or cost is None or rows is None:
            continue
        A = np.array(app, dtype=np.float64)  # (T, P), None -> NaN
        C = np.array(cost, dtype=np.float64)
        if A.ndim != 2 or A.shape != C.shape:
            continue
        row_of = {int(t): r for r, t in enumerate(rows)}
        pairs = [(row_of[int(t)], int(p), int(t)) for t, p in matched if int(t) in row_of]
        if len(pairs) < 2:
            continue
        r_idx = np.array([r for r, _, _ in pairs])
        p_idx = np.array([p for _, p, _ in pairs])
        ids = [t for _, _, t in pairs]
        sub_a = A[np.ix_(r_idx, p_idx)]  # (M, M): matched track i against the pose of matched track k
        sub_c = C[np.ix_(r_idx, p_idx)]
        own_a, own_c = np.diag(sub_a), np.diag(sub_c)
        app_margin = sub_a + sub_a.T - own_a[:, None] - own_a[None]  # > 0: appearance agrees with the choice
        cost_margin = sub_c + sub_c.T - own_c[:, None] - own_c[None]
        with np.errstate(invalid="ignore"):
            doubtful = np.triu(app_margin < -config.appearance_margin, 1)
        for i, k in zip(*np.nonzero(doubtful), strict=True):
            low, high = sorted((ids[i], ids[k]))
            out.append(LinkRisk(int(doc["frame"]), low, high, float(-app_margin[i, k]), float(cost_margin[i, k])))
    return out


# --- the queue -------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ReviewQueue:
    """The findings of one state of the tracks and the flags they make, most severe first."""

    tracks: Tracks
    config: ReviewConfig
    fps: float
    bounds: np.ndarray | None
    link_hits: tuple[Finding, ...]  # in the tracker's ids, mapped through ``raw`` when flags are made
    raw: Tracks | None
    hits: tuple[Finding, ...]
    flags: tuple[Flag, ...] = field(default=())

    def update(self, tracks: Tracks) -> ReviewQueue:
        """The queue of ``tracks``, an edit of ``self.tracks``: only the frames whose content changed (and
        the frame after each, for the motion they start) and the tracks present there are recomputed."""
        old = self.tracks
        if len(old.frames) != len(tracks.frames):
            return build_queue(
                tracks, config=self.config, fps=self.fps, bounds=self.bounds, links=self.link_hits, raw_tracks=self.raw
            )
        changed = [i for i, (a, b) in enumerate(zip(old.frames, tracks.frames, strict=True)) if a is not b]
        if not changed:
            return replace(self, tracks=tracks)
        reach = max(1, int(round(self.config.lookback_s * self.fps))) + 2  # frames whose motion uses a changed one
        rows = sorted({j for i in changed for j in range(i, i + reach) if j < len(tracks.frames)})
        frames = {int(tracks.frames[i].frame) for i in rows}
        ids = {int(x) for i in changed for ft in (old.frames[i], tracks.frames[i]) for x in ft.ids.tolist()}
        kept = [
            h
            for h in self.hits
            if not ((h.per_frame and h.frame in frames) or (not h.per_frame and ids & set(h.tracks)))
        ]
        fresh = [h for r in _runs(rows) for h in frame_findings(tracks, r, self.config, self.fps)]
        fresh += track_findings(tracks, ids, self.config, self.fps, self.bounds)
        hits = tuple(kept + fresh)
        flags = _flags(hits, self.link_hits, tracks, self.raw, self.config)
        return replace(self, tracks=tracks, hits=hits, flags=flags)


def build_queue(
    tracks: Tracks,
    *,
    config: ReviewConfig | None = None,
    fps: float = 25.0,
    bounds: np.ndarray | None = None,
    links: Sequence[LinkRisk] | Sequence[Finding] = (),
    raw_tracks: Tracks | None = None,
) -> ReviewQueue:
    """The review queue of ``tracks``. ``links``: the run's ``link_risks`` (tracker ids; ``raw_tracks``, the
    run's own tracks.json, maps them to the corrected ids of ``tracks``). ``bounds``: see ``_track_hits``."""
    config = config or ReviewConfig()
    link_hits = tuple(h if isinstance(h, Finding) else _link_hit(h) for h in links)
    if not len(tracks.frames):
        return ReviewQueue(tracks, config, fps, bounds, link_hits, raw_tracks, ())
    hits = frame_findings(tracks, range(len(tracks.frames)), config, fps)
    hits += track_findings(tracks, tracks.ids.tolist(), config, fps, bounds)
    flags = _flags(hits, link_hits, tracks, raw_tracks, config)
    return ReviewQueue(tracks, config, fps, bounds, link_hits, raw_tracks, tuple(hits), flags)


def compute_flags(tracks: Tracks, **kwargs: Any) -> tuple[Flag, ...]:
    """``build_queue(tracks, ...).flags``."""
    return build_queue(tracks, **kwargs).flags


def _link_hit(r: LinkRisk) -> Finding:
    a, b = sorted((r.track_a, r.track_b))
    return Finding(
        "identity",
        r.frame,
        (a, b),
        float(np.clip(0.6 + 0.3 * (r.appearance_margin - 0.3), 0.0, 0.9)),
        {"op": "swap", "id_a": a, "id_b": b, "from_frame": r.frame, "to_frame": None},
        f"appearance preferred the other assignment by {r.appearance_margin:.2f}; location decided",
        True,
    )


def _map_link_hit(h: Finding, tracks: Tracks, raw: Tracks | None) -> Finding | None:
    """A link hit in the corrected ids of ``tracks`` (None where its poses are gone)."""
    if raw is None:
        return h
    i, k = raw.position(h.frame), tracks.position(h.frame)
    if i is None or k is None:
        return None
    ft_raw, ft = raw.frames[i], tracks.frames[k]
    mapped = []
    for t in h.tracks:
        row = ft_raw.index_of(t)
        if row is None:
            return None
        same = np.flatnonzero(np.all(ft.joints[:, ROOT] == ft_raw.joints[row, ROOT], axis=-1))
        if not same.size:
            return None
        mapped.append(int(ft.ids[same[0]]))
    a, b = sorted(mapped)
    return replace(
        h, tracks=(a, b), suggestion={"op": "swap", "id_a": a, "id_b": b, "from_frame": h.frame, "to_frame": None}
    )


def _runs(rows: Sequence[int]) -> list[range]:
    out: list[range] = []
    for r in rows:
        if out and out[-1].stop == r:
            out[-1] = range(out[-1].start, r + 1)
        else:
            out.append(range(r, r + 1))
    return out


def _flags(
    hits: Sequence[Finding], link_hits: Sequence[Finding], tracks: Tracks, raw: Tracks | None, config: ReviewConfig
) -> tuple[Flag, ...]:
    """Join findings of one kind and tracks that lie within ``join_frames`` of each other into flags."""
    mapped = [m for h in link_hits if (m := _map_link_hit(h, tracks, raw)) is not None]
    # A swap makes both tracks jump: the identity flag says it, the jumps would only repeat it.
    swapped = {(t, h.frame + d) for h in [*hits, *mapped] if h.kind == "identity" for t in h.tracks for d in (-1, 0, 1)}
    kept = [h for h in hits if not (h.kind == "anomaly" and (h.tracks[0], h.frame) in swapped)]
    groups: dict[tuple[str, tuple[int, ...]], list[Finding]] = {}
    for h in sorted([*kept, *mapped], key=lambda h: h.frame):
        groups.setdefault((h.kind, h.tracks), []).append(h)
    flags: list[Flag] = []
    for (kind, ids), group in groups.items():
        run: list[Finding] = []
        for item in [*group, None]:
            if item is not None and (not run or item.frame - run[-1].frame <= config.join_frames):
                run.append(item)
                continue
            worst = max(run, key=lambda x: x.severity)
            lead = next((x for x in run if x.suggestion is not None), worst)
            suggestion = lead.suggestion
            if kind == "duplicate" and suggestion is not None:
                suggestion = {**suggestion, "from_frame": run[0].frame, "to_frame": run[-1].frame}
            first = run[0].frame
            flags.append(
                Flag(
                    id=f"{kind}:{'-'.join(str(t) for t in ids)}:{first}",
                    kind=kind,
                    first_frame=first,
                    last_frame=max(max(x.last_frame or x.frame for x in run), first),
                    tracks=ids,
                    severity=worst.severity,
                    suggestion=suggestion,
                    reason=worst.reason + (f" ({len(run)} frames)" if len(run) > 1 else ""),
                )
            )
            run = [item] if item is not None else []
    flags.sort(key=lambda f: (-f.severity, f.first_frame, f.id))
    return tuple(flags)


def space_bounds(center: np.ndarray, size: np.ndarray, R_world_space: np.ndarray | None = None) -> np.ndarray | None:
    """The floor rectangle [[x0, y0], [x1, y1]] (world mm) of a capture space whose axes are the world's
    (None for a rotated space: the edge test is then skipped rather than done in the wrong axes)."""
    if R_world_space is not None and not np.allclose(R_world_space, np.eye(3)):
        return None
    c, s = np.asarray(center, dtype=np.float64), np.asarray(size, dtype=np.float64)
    return np.array([c[:2] - s[:2] / 2, c[:2] + s[:2] / 2])

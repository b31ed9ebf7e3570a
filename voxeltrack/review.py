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

Per-frame findings (identity, duplicate) need only two or three consecutive frames; per-track findings need
the whole track. ``ReviewQueue.update`` therefore recomputes, after an edit, the frames it touched and the
tracks present in them, and keeps everything else.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from .skeleton import BONES, FLIP, ROOT, J  # noqa: I001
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
    a frame (another track may have taken its person). ``join_frames``: findings of one kind and tracks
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
class _Hit:
    """One finding at one frame, before findings are joined into flags."""

    kind: str
    frame: int
    tracks: tuple[int, ...]
    severity: float
    suggestion: dict[str, Any] | None
    reason: str
    per_frame: bool  # found from consecutive frames (recomputed per touched frame) or from a whole track
    last_frame: int | None = None  # where a finding spans frames (a ghost's track, a fragment's gap)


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


# --- per-frame findings ----------------------------------------------------------------------------------


def _frame_hits(tracks: Tracks, rows: range, config: ReviewConfig, fps: float) -> list[_Hit]:
    """Identity and duplicate findings at the frames ``rows`` (indices into ``tracks.frames``)."""
    hits: list[_Hit] = []
    frames = tracks.frames
    step = config.max_speed_mm_s / fps
    lookback = max(1, int(round(config.lookback_s * fps)))
    row_maps: dict[int, dict[int, int]] = {}
    for i in rows:
        ft = frames[i]
        if len(ft) < 2:
            continue
        joints = ft.joints[:, :15]  # (P, 15, 3)
        ids = ft.ids
        P = len(ft)
        upper = np.triu(np.ones((P, P), dtype=bool), 1)
        # Duplicates: two poses of this frame that are one person.
        centroid = joints.mean(axis=1)  # (P, 3)
        gap = centroid[:, None] - centroid[None]
        near = np.einsum("abk,abk->ab", gap, gap) < (2 * config.duplicate_mm) ** 2
        for a, b in zip(*np.nonzero(near & upper), strict=True):
            d = float(np.linalg.norm(joints[a] - joints[b], axis=-1).mean())
            if d < config.duplicate_mm:
                weak, strong = (a, b) if ft.scores[a] < ft.scores[b] else (b, a)
                hits.append(
                    _Hit(
                        "duplicate",
                        ft.frame,
                        (int(ids[weak]), int(ids[strong])),
                        0.6 + 0.3 * (1 - d / config.duplicate_mm),
                        {"op": "delete", "track_id": int(ids[weak])},
                        f"poses of tracks {int(ids[weak])} and {int(ids[strong])} {d:.0f} mm apart (mean joint)",
                        True,
                    )
                )
        recent = _recent(tracks, i, lookback, row_maps)
        if len(recent) < 2:
            continue
        rec_ids = list(recent)
        predicted = np.stack([_predict(tracks, recent[t], ft.frame, step, row_maps) for t in rec_ids])  # (R, 15, 3)
        diff = predicted[:, None] - joints[None]
        D = np.sqrt(np.einsum("rpjk,rpjk->rpj", diff, diff)).mean(-1)  # (R, P): track r's prediction -> pose p
        row_now = _row_map(row_maps, frames, i)
        here = np.array([t in row_now for t in rec_ids])
        present = np.flatnonzero(here)  # (C,) rows of D of the tracks in this frame
        cols = np.array([row_now[rec_ids[k]] for k in present], dtype=np.int64)  # (C,) their poses
        own = D[present, cols]  # (C,)
        # Both tracks here: would the swapped assignment fit the motion as well? (swapped - chosen, mm)
        pair = D[np.ix_(present, cols)]  # (C, C): track a's prediction -> the pose of track b
        margin = pair + pair.T - own[:, None] - own[None]
        for x, y in zip(*np.nonzero(np.triu(margin < config.swap_margin_mm, 1)), strict=True):
            m = float(margin[x, y])
            hits.append(
                _identity(rec_ids[present[x]], rec_ids[present[y]], ft.frame, m, config, "would fit the motion")
            )
        # A track not here: did one that is take its person? (on the scale of a pair's margin)
        absent = np.flatnonzero(~here)
        if absent.size:
            taken = 2 * (D[np.ix_(absent, cols)] - own[None])  # (B, C)
            for b, x in zip(*np.nonzero(taken < -config.swap_margin_mm), strict=True):
                m = float(taken[b, x])
                hits.append(
                    _identity(rec_ids[present[x]], rec_ids[absent[b]], ft.frame, m, config, "(one just lost) fits")
                )
    return hits


def _row_map(cache: dict[int, dict[int, int]], frames: Sequence[Any], i: int) -> dict[int, int]:
    """Track id -> row in frame ``i``, computed once per frame."""
    hit = cache.get(i)
    if hit is None:
        hit = cache[i] = {t: r for r, t in enumerate(frames[i].ids.tolist())}
    return hit


def _identity(ta: int, tb: int, frame: int, margin: float, config: ReviewConfig, how: str) -> _Hit:
    ta, tb = sorted((int(ta), int(tb)))
    better = "better" if margin < 0 else "almost as well"
    return _Hit(
        "identity",
        frame,
        (ta, tb),
        float(np.clip(0.7 + 0.3 * (config.swap_margin_mm - margin) / 500.0, 0.0, 1.0)),
        {"op": "swap", "id_a": ta, "id_b": tb, "from_frame": frame, "to_frame": None},
        f"tracks {ta} and {tb} swapped {how} {better} (margin {margin:.0f} mm)",
        True,
    )


def _recent(tracks: Tracks, i: int, lookback: int, cache: dict[int, dict[int, int]]) -> dict[int, tuple[int, int]]:
    """Tracks seen in the ``lookback`` frames before row ``i``: id -> (row of its last pose, its index)."""
    out: dict[int, tuple[int, int]] = {}
    frame = tracks.frames[i].frame
    for j in range(i - 1, max(i - 1 - lookback, -1), -1):
        if frame - tracks.frames[j].frame > lookback:
            break
        for t, r in _row_map(cache, tracks.frames, j).items():
            out.setdefault(t, (j, r))
    return out


def _predict(
    tracks: Tracks, last: tuple[int, int], frame: int, step: float, cache: dict[int, dict[int, int]]
) -> np.ndarray:
    """Track's pose (15, 3) mm carried from its last frame to ``frame`` by its centroid velocity (from the
    frame before it, when there is one), at most ``step`` mm per frame."""
    j, r = last
    ft = tracks.frames[j]
    pose = ft.joints[r, :15]
    if j == 0:
        return pose
    before = tracks.frames[j - 1]
    k = _row_map(cache, tracks.frames, j - 1).get(int(ft.ids[r]))
    if k is None or ft.frame - before.frame != 1:
        return pose
    velocity = pose.mean(0) - before.joints[k, :15].mean(0)
    speed = float(np.sqrt(velocity @ velocity))
    velocity = velocity * min(1.0, step / max(speed, 1e-9))  # a jump predicts nothing
    return pose + velocity * (frame - ft.frame)


# --- per-track findings ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Summary:
    """What the per-track findings need of one track: frames (T,), centroids (T, 3) mm, mean score."""

    frames: np.ndarray
    centroids: np.ndarray
    mean_score: float


def _trajectories(tracks: Tracks) -> dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Every track's ``(frames (T,), joints (T, 15, 3) mm, scores (T,))``, in one pass over the frames
    (``Tracks.trajectory`` per track would search every frame once per track)."""
    rows: dict[int, tuple[list[int], list[np.ndarray], list[float]]] = {}
    for ft in tracks.frames:
        for r, t in enumerate(ft.ids.tolist()):
            entry = rows.setdefault(t, ([], [], []))
            entry[0].append(ft.frame)
            entry[1].append(ft.joints[r, :15])
            entry[2].append(float(ft.scores[r]))
    return {t: (np.array(f, dtype=np.int64), np.stack(j), np.array(s)) for t, (f, j, s) in rows.items()}


def _summaries(paths: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]]) -> dict[int, _Summary]:
    return {t: _Summary(f, j.mean(axis=1), float(s.mean())) for t, (f, j, s) in paths.items()}


def _track_hits(
    tracks: Tracks, ids: Iterable[int], config: ReviewConfig, fps: float, bounds: np.ndarray | None
) -> list[_Hit]:
    """Ghost and anomaly findings of the tracks ``ids``, and fragments that end or start in one of them.
    ``bounds`` (2, 2): the space's floor [[x0, y0], [x1, y1]] in world mm, or None (no edge test)."""
    ids = sorted({int(t) for t in ids})
    paths = _trajectories(tracks)
    everyone = _summaries(paths)
    hits: list[_Hit] = []
    first, last = int(tracks.frame_numbers[0]), int(tracks.frame_numbers[-1])
    for t in ids:
        s = everyone.get(t)
        if s is None:
            continue
        n = int(s.frames.size)
        if n < config.ghost_s * fps or s.mean_score < config.ghost_score:
            why = f"{n} frames" if n < config.ghost_s * fps else f"mean score {s.mean_score:.2f}"
            hits.append(
                _Hit(
                    "ghost",
                    int(s.frames[0]),
                    (t,),
                    0.5
                    + 0.4 * max(1 - n / (config.ghost_s * fps), 1 - s.mean_score / max(config.ghost_score, 1e-9), 0),
                    {"op": "delete", "track_id": t},
                    f"track {t}: {why}, likely no person",
                    False,
                    int(s.frames[-1]),
                )
            )
            continue  # a ghost's anomalies and fragments add nothing
        hits += _anomalies(paths[t][0], paths[t][1], t, s, config, fps)
    # Fragments: pair each end with the nearest start that can continue it (ids touched on either side).
    wanted = set(ids)
    starts = sorted(((int(s.frames[0]), t) for t, s in everyone.items()), key=lambda x: x[0])
    reach_frames = config.fragment_gap_s * fps
    for t, s in everyone.items():
        end = int(s.frames[-1])
        if end >= last or not _inside(s.centroids[-1], bounds, config.edge_mm):
            continue
        best = None
        for start, u in starts:
            if u == t or start <= end or start - end > reach_frames or start == first:
                continue
            if t not in wanted and u not in wanted:
                continue
            other = everyone[u]
            if not _inside(other.centroids[0], bounds, config.edge_mm):
                continue
            gap_s = (start - end) / fps
            d = float(np.linalg.norm(other.centroids[0, :2] - s.centroids[-1, :2]))
            reach = config.fragment_mm + config.walk_speed_mm_s * gap_s
            if d <= reach and (best is None or d / reach < best[0]):
                best = (d / reach, u, start, d)
        if best is not None:
            ratio, u, start, d = best
            hits.append(
                _Hit(
                    "fragment",
                    end,
                    (t, u),
                    0.55 + 0.35 * (1 - ratio),
                    {"op": "merge", "keep_id": t, "other_id": u},
                    f"track {t} ends at frame {end} and track {u} starts {d:.0f} mm away at frame {start}",
                    False,
                    start,
                )
            )
    return hits


def _inside(point: np.ndarray, bounds: np.ndarray | None, margin: float) -> bool:
    if bounds is None:
        return True
    return bool(np.all(point[:2] >= bounds[0] + margin) and np.all(point[:2] <= bounds[1] - margin))


def _anomalies(
    frames: np.ndarray, joints: np.ndarray, t: int, s: _Summary, config: ReviewConfig, fps: float
) -> list[_Hit]:
    """Bone, flip and jump findings of track ``t``: ``frames`` (T,), ``joints`` (T, 15, 3) mm."""
    hits = []
    a = np.array([b[0] for b in BONES])
    b = np.array([b[1] for b in BONES])
    length = np.linalg.norm(joints[:, a] - joints[:, b], axis=-1)  # (T, B) mm
    median = np.median(length, axis=0)  # (B,)
    deviation = np.abs(length - median)
    # A bone must be off in proportion and by more than the track's own noise (the estimator's error).
    spread = np.maximum(config.bone_mm, 6 * 1.4826 * np.median(deviation, axis=0))  # (B,)
    ratio = np.maximum(length, 1.0) / np.maximum(median, 1.0)
    off = ((ratio > config.bone_ratio) | (ratio < 1 / config.bone_ratio)) & (deviation > spread)  # (T, B)
    worst = np.max(np.where(off, np.maximum(ratio, 1 / np.maximum(ratio, 1e-9)), 0.0), axis=1)  # (T,)
    for k in np.flatnonzero(off.any(axis=1)).tolist():
        reason = f"track {t}: a bone {worst[k]:.2f}x its median length"
        hits.append(_anomaly(t, int(frames[k]), float(worst[k] - 1), reason))
    consecutive = np.diff(frames) == 1
    hips = joints[:, J["l_hip"], :2] - joints[:, J["r_hip"], :2]
    shoulders = joints[:, J["l_shoulder"], :2] - joints[:, J["r_shoulder"], :2]
    side = hips + shoulders  # (T, 2): left minus right, on the floor
    cos = np.sum(side[1:] * side[:-1], axis=1) / np.maximum(
        np.linalg.norm(side[1:], axis=1) * np.linalg.norm(side[:-1], axis=1), 1e-9
    )
    # A flip turns the body half round in one frame; the mirrored pose fits the last one better than this one.
    mirrored = np.linalg.norm(joints[1:, list(FLIP)] - joints[:-1], axis=-1).mean(-1)
    plain = np.linalg.norm(joints[1:] - joints[:-1], axis=-1).mean(-1)
    # ... while the face still points the same way (a person turning round turns the nose too).
    facing = joints[:, J["nose"], :2] - joints[:, J["neck"], :2]
    same_way = np.sum(facing[1:] * facing[:-1], axis=1) > 0
    for k in np.flatnonzero(consecutive & (cos < -0.5) & (mirrored < plain) & same_way).tolist():
        hits.append(_anomaly(t, int(frames[k + 1]), 0.8, f"track {t}: left and right flipped"))
    speed = np.linalg.norm(np.diff(s.centroids, axis=0), axis=1) / (np.diff(frames) / fps)  # mm/s
    for k in np.flatnonzero(speed > config.max_speed_mm_s).tolist():
        hits.append(
            _anomaly(
                t,
                int(frames[k + 1]),
                min(1.0, speed[k] / config.max_speed_mm_s - 1),
                f"track {t}: jumps at {speed[k] / 1000:.1f} m/s",
            )
        )
    return hits


def _anomaly(t: int, frame: int, excess: float, reason: str) -> _Hit:
    return _Hit("anomaly", frame, (t,), float(np.clip(0.4 + 0.4 * excess, 0.0, 0.9)), None, reason, False)


# --- the queue -------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ReviewQueue:
    """The findings of one state of the tracks and the flags they make, most severe first."""

    tracks: Tracks
    config: ReviewConfig
    fps: float
    bounds: np.ndarray | None
    link_hits: tuple[_Hit, ...]  # in the tracker's ids, mapped through ``raw`` when flags are made
    raw: Tracks | None
    hits: tuple[_Hit, ...]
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
        fresh = [h for r in _runs(rows) for h in _frame_hits(tracks, r, self.config, self.fps)]
        fresh += _track_hits(tracks, ids, self.config, self.fps, self.bounds)
        hits = tuple(kept + fresh)
        flags = _flags(hits, self.link_hits, tracks, self.raw, self.config)
        return replace(self, tracks=tracks, hits=hits, flags=flags)


def build_queue(
    tracks: Tracks,
    *,
    config: ReviewConfig | None = None,
    fps: float = 25.0,
    bounds: np.ndarray | None = None,
    links: Sequence[LinkRisk] | Sequence[_Hit] = (),
    raw_tracks: Tracks | None = None,
) -> ReviewQueue:
    """The review queue of ``tracks``. ``links``: the run's ``link_risks`` (tracker ids; ``raw_tracks``, the
    run's own tracks.json, maps them to the corrected ids of ``tracks``). ``bounds``: see ``_track_hits``."""
    config = config or ReviewConfig()
    link_hits = tuple(h if isinstance(h, _Hit) else _link_hit(h) for h in links)
    if not len(tracks.frames):
        return ReviewQueue(tracks, config, fps, bounds, link_hits, raw_tracks, ())
    hits = _frame_hits(tracks, range(len(tracks.frames)), config, fps)
    hits += _track_hits(tracks, tracks.ids.tolist(), config, fps, bounds)
    flags = _flags(hits, link_hits, tracks, raw_tracks, config)
    return ReviewQueue(tracks, config, fps, bounds, link_hits, raw_tracks, tuple(hits), flags)


def compute_flags(tracks: Tracks, **kwargs: Any) -> tuple[Flag, ...]:
    """``build_queue(tracks, ...).flags``."""
    return build_queue(tracks, **kwargs).flags


def _link_hit(r: LinkRisk) -> _Hit:
    a, b = sorted((r.track_a, r.track_b))
    return _Hit(
        "identity",
        r.frame,
        (a, b),
        float(np.clip(0.6 + 0.3 * (r.appearance_margin - 0.3), 0.0, 0.9)),
        {"op": "swap", "id_a": a, "id_b": b, "from_frame": r.frame, "to_frame": None},
        f"appearance preferred the other assignment by {r.appearance_margin:.2f}; location decided",
        True,
    )


def _map_link_hit(h: _Hit, tracks: Tracks, raw: Tracks | None) -> _Hit | None:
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
    hits: Sequence[_Hit], link_hits: Sequence[_Hit], tracks: Tracks, raw: Tracks | None, config: ReviewConfig
) -> tuple[Flag, ...]:
    """Join findings of one kind and tracks that lie within ``join_frames`` of each other into flags."""
    mapped = [m for h in link_hits if (m := _map_link_hit(h, tracks, raw)) is not None]
    # A swap makes both tracks jump: the identity flag says it, the jumps would only repeat it.
    swapped = {(t, h.frame + d) for h in [*hits, *mapped] if h.kind == "identity" for t in h.tracks for d in (-1, 0, 1)}
    kept = [h for h in hits if not (h.kind == "anomaly" and (h.tracks[0], h.frame) in swapped)]
    groups: dict[tuple[str, tuple[int, ...]], list[_Hit]] = {}
    for h in sorted([*kept, *mapped], key=lambda h: h.frame):
        groups.setdefault((h.kind, h.tracks), []).append(h)
    flags: list[Flag] = []
    for (kind, ids), group in groups.items():
        run: list[_Hit] = []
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

"""What the review queue finds, frame by frame and track by track (``review.py`` joins findings into flags).

World mm, frames in the session's numbering; ``config`` is a ``review.ReviewConfig`` (its docstring has the
thresholds). Per-frame findings (identity, duplicate) use the frames within ``config.lookback_s`` before a
frame; per-track findings (ghost, fragment, anomaly) use whole tracks.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from .skeleton import BONES, FLIP, J
from .tracks import Tracks

if TYPE_CHECKING:
    from .review import ReviewConfig


@dataclass(frozen=True)
class Finding:
    """One finding at one frame, before findings are joined into flags."""

    kind: str
    frame: int
    tracks: tuple[int, ...]
    severity: float
    suggestion: dict[str, Any] | None
    reason: str
    per_frame: bool  # found from consecutive frames (recomputed per touched frame) or from a whole track
    last_frame: int | None = None  # where a finding spans frames (a ghost's track, a fragment's gap)


# --- per-frame findings ----------------------------------------------------------------------------------


def frame_findings(tracks: Tracks, rows: range, config: ReviewConfig, fps: float) -> list[Finding]:
    """Identity and duplicate findings at the frames ``rows`` (indices into ``tracks.frames``)."""
    hits: list[Finding] = []
    frames = tracks.frames
    step = config.max_speed_mm_s / fps
    lookback = max(1, int(round(config.lookback_s * fps)))
    row_maps: dict[int, dict[int, int]] = {}
    centroids: dict[int, np.ndarray] = {}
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
                    Finding(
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
        predicted = np.stack([_predict(tracks, recent[t], ft.frame, step, row_maps, centroids) for t in rec_ids])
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


def _centroids(cache: dict[int, np.ndarray], frames: Sequence[Any], i: int) -> np.ndarray:
    """(P, 3) mm: the mean of each pose's 15 joints in frame ``i``, computed once per frame."""
    hit = cache.get(i)
    if hit is None:
        hit = cache[i] = frames[i].joints[:, :15].mean(axis=1)
    return hit


def _row_map(cache: dict[int, dict[int, int]], frames: Sequence[Any], i: int) -> dict[int, int]:
    """Track id -> row in frame ``i``, computed once per frame."""
    hit = cache.get(i)
    if hit is None:
        hit = cache[i] = {t: r for r, t in enumerate(frames[i].ids.tolist())}
    return hit


def _identity(ta: int, tb: int, frame: int, margin: float, config: ReviewConfig, how: str) -> Finding:
    ta, tb = sorted((int(ta), int(tb)))
    better = "better" if margin < 0 else "almost as well"
    return Finding(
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
    tracks: Tracks,
    last: tuple[int, int],
    frame: int,
    step: float,
    cache: dict[int, dict[int, int]],
    centroids: dict[int, np.ndarray],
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
    velocity = _centroids(centroids, tracks.frames, j)[r] - _centroids(centroids, tracks.frames, j - 1)[k]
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


def track_findings(
    tracks: Tracks, ids: Iterable[int], config: ReviewConfig, fps: float, bounds: np.ndarray | None
) -> list[Finding]:
    """Ghost and anomaly findings of the tracks ``ids``, and fragments that end or start in one of them.
    ``bounds`` (2, 2): the space's floor [[x0, y0], [x1, y1]] in world mm, or None (no edge test)."""
    ids = sorted({int(t) for t in ids})
    paths = _trajectories(tracks)
    everyone = _summaries(paths)
    hits: list[Finding] = []
    first, last = int(tracks.frame_numbers[0]), int(tracks.frame_numbers[-1])
    for t in ids:
        s = everyone.get(t)
        if s is None:
            continue
        n = int(s.frames.size)
        if n < config.ghost_s * fps or s.mean_score < config.ghost_score:
            why = f"{n} frames" if n < config.ghost_s * fps else f"mean score {s.mean_score:.2f}"
            hits.append(
                Finding(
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
        hits += _resumed(paths[t][0], paths[t][1], t, config, fps)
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
                Finding(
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
) -> list[Finding]:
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


def _resumed(frames: np.ndarray, joints: np.ndarray, t: int, config: ReviewConfig, fps: float) -> list[Finding]:
    """A track that comes back after a gap with another build: its bones, median over ``build_window_s``
    either side, differ by more than ``build_mm`` on average and by four times what the track's own noise
    gives medians. A tracker that lost a person and took up someone else does this."""
    gaps = np.flatnonzero(np.diff(frames) > 1)
    if not gaps.size:
        return []
    a = np.array([b[0] for b in BONES])
    b = np.array([b[1] for b in BONES])
    length = np.linalg.norm(joints[:, a] - joints[:, b], axis=-1)  # (T, B) mm
    w = max(3, int(round(config.build_window_s * fps)))
    hits = []
    for k in gaps.tolist():
        before, after = length[max(0, k + 1 - w) : k + 1], length[k + 1 : k + 1 + w]
        if len(before) < 3 or len(after) < 3:
            continue
        med_before, med_after = np.median(before, axis=0), np.median(after, axis=0)  # (B,)
        change = float(np.abs(med_after - med_before).mean())
        # Each side's own spread (a whole-track spread would count the change itself as noise).
        spread = np.concatenate([before - med_before, after - med_after])
        noise = 1.4826 * np.median(np.abs(spread), axis=0)  # (B,) mm per frame
        n = min(len(before), len(after))
        expected = float(noise.mean()) * 1.25 * np.sqrt(2.0 / n) * 0.8  # mean |difference of two medians|
        if change > max(config.build_mm, 4 * expected):
            f, gap = int(frames[k + 1]), int(frames[k + 1] - frames[k] - 1)
            hits.append(
                Finding(
                    "identity",
                    f,
                    (t,),
                    float(np.clip(0.6 + 0.3 * change / (4 * config.build_mm), 0.0, 0.95)),
                    {"op": "split", "track_id": t, "at_frame": f, "new_id": None},
                    f"track {t} resumes after {gap} missing frames with another build (bones {change:.0f} mm off)",
                    False,
                )
            )
    return hits


def _anomaly(t: int, frame: int, excess: float, reason: str) -> Finding:
    return Finding("anomaly", frame, (t,), float(np.clip(0.4 + 0.4 * excess, 0.0, 0.9)), None, reason, False)

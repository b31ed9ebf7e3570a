"""Online linking of 3D poses into tracks: costs, assignment with a spatial gate, the track life cycle.

The paper's tracker (section "Tracking Framework"), frame by frame:

- Costs between the active tracks (rows) and this frame's poses (columns). Location: the euclidean distance of
  the track's last pose to each pose, mean over the 15 joints (each capped at twice ``gate_mm``), mm,
  normalised to [0, 1] (by default divided by the one-frame gate; ``location_norm="max"``: per track by its
  largest distance to this frame's poses, the paper's words taken literally; see ``LOCATION_NORMS``).
  Appearance: cosine distance ``1 - cos`` between the track's Re-ID feature and the pose's fused feature.
  Final cost: the mean of the two (location alone where a feature is missing on either side).
- Hungarian assignment (scipy's ``linear_sum_assignment``). Pairs beyond the gate get a large finite cost
  (scipy raises on infeasible ``inf`` matrices) and are dropped afterwards: "rejected by the gate". The gate
  is a mean-joint distance that grows with the frames the track went unseen, since its person kept walking.
- Weak poses (``may_start`` false; the pipeline's root scores between ``continue_score`` and ``min_score``)
  only continue tracks: a second assignment, after the first has placed the strong poses, offers them the
  tracks still unmatched that were matched in each of the last ``weak_streak`` frames, under the same costs
  and gate; a weak pose nothing takes gets id 0 and is dropped.
  ByteTrack's second association, in 3D: a person who fades for a few frames (seen by two views at the edge
  of the space) keeps their track, while a faint ghost never starts one.
- The assignment may leave a track and a pose unmatched (each at half the dearest cost in the gate, so every
  pair in the gate is worth taking on its own): a square assignment must pair all it can, and in a close group
  it took a track onto a neighbour and the neighbour's track onto a pose straddling both, over one good pair.
- Unmatched strong poses start new tracks (ids 1, 2, ... never reused). After the tracker's first frame a new
  track is tentative (SORT's ``min_hits``): its poses get no id until it is matched in ``confirm_frames``
  consecutive frames, and it goes at its first miss. In a close group a pose straddling two people, or a
  duplicate beside someone tracked, lives a frame or two: it is never recorded, nor does it take a real
  person's pose from a confirmed track (tentative tracks are offered the poses the confirmed ones left). A
  person who walks in is still recorded from their first frame: the caller holds back the last
  ``confirm_frames - 1`` frames' ``Links``, and the frame that confirms a track names the poses it had in them
  (``Links.backfill``), which then get its id (``backfill_ids``; the pipeline's ``Serial`` therefore publishes a
  frame ``confirm_frames - 1`` frames after tracking it). A track that dies tentative is never recorded. A
  track unmatched for more than ``max_missed`` frames is retired for good. A matched track's feature becomes
  ``momentum * old + (1 - momentum) * new``, renormalised (FairMOT's linear blending).

``Links`` records everything a decision used, so the app can show why two poses were (not) linked.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.optimize import linear_sum_assignment

from .appearance import fuse
from .occlusion import Occlusion, _nan_to_none
from .poses import Poses3D
from .tracks import NO_TRACK

# How a track's distances to this frame's poses become costs in [0, 1]: divided by ``gate_mm`` (1 at the
# one-frame gate and beyond), or by the track's largest distance to this frame's poses (the literal reading of
# the paper's per-tracklet normalisation). Measured on the synthetic sequences (bench/tracking.py): "max" makes a
# 400 mm error cost about as much as 40 mm when someone stands at the far wall, so next to appearance the
# location hardly counts; dividing by each track's grown gate instead favours stale tracks.
LOCATION_NORMS = ("gate", "max")

# Cost of a pair outside the gate: larger than any sum of real costs (each is at most 1.5), yet finite.
_FORBIDDEN = 1e6


@dataclass(frozen=True)
class TrackerConfig:
    """Settings of the tracker. Distances in mm (mean over joints), frames as counted by the caller.

    ``gate_mm``: largest distance at which a track last seen in the previous frame may take a pose. People
    walk at most ~2 m/s and the estimate's joints move ~20 mm frame to frame, so at 25-60 fps the true pose is
    within ~100 mm (synthetic sequences at 25 fps: median 51, max 125 mm; the nearest other person is never
    under 440 mm); 500 mm leaves room for bad joints while refusing most neighbours.
    ``gate_growth_mm``: added per further frame a track went unseen (100 mm per frame ~ 2.5 m/s at 25 fps).
    ``max_missed``: a track unmatched for more than this many frames is retired (the paper's 30).
    ``momentum``: weight of the old feature in the track's appearance update (FairMOT's 0.9).
    ``use_appearance`` / ``use_location``: which cues enter the cost. Without location, a pair whose
    appearance is unknown (no feature on either side) still falls back to its location cost.
    ``use_occlusion``: fuse per-view features with the occlusion weights; otherwise with equal weights over
    the views that see the root (the paper's "just adding them"). ``location_norm``: see ``LOCATION_NORMS``.
    ``weak_streak``: a track takes a weak pose only after this many consecutive matched frames (module doc).
    ``confirm_frames``: a track started after the tracker's first frame is tentative until matched in this many
    consecutive frames: its poses get no id until then (``Links.backfill`` names them once it is), and it goes
    as soon as it misses a frame (module doc). 1: every track is confirmed at once.
    """

    gate_mm: float = 500.0
    gate_growth_mm: float = 100.0
    max_missed: int = 30
    momentum: float = 0.9
    use_appearance: bool = True
    use_occlusion: bool = True
    use_location: bool = True
    location_norm: str = "gate"
    # 2 (was 5): in close groups the weak poses are mostly a person who flickers out, so a track two frames old may
    # take one. ``voxeltrack bench groups`` sequences, 150 frames, 5 -> 2: ungrouped seed 0 MOTA 89.1 -> 89.2, IDF1
    # 93.4 -> 93.5, switches 59 -> 56; ungrouped seed 1 93.2 -> 93.4, 96.3 -> 96.4, 28 -> 26; grouped seed 1 96.1 ->
    # 96.8, 98.0 -> 98.4, 0 switches; grouped seed 0 the same (3: seed 0 ungrouped stays at 5's figures, the rest as
    # 2). The synthetic demo session's and the Pose2Sim demo's tracks stay the same, byte for byte, from 0 to 5:
    # neither tests the ghosts the rule guards against (docs/benchmarks.md), so 1 waits for a set that does.
    weak_streak: int = 2
    # 3: a ghost or a duplicate that lives two frames is never recorded (``voxeltrack bench groups``, before the
    # ungrouped tree's neck rule: 5 track ids for 4 people -> 4 on both sequences that had one, ungrouped seed
    # 1's duplicates 1.0% -> 0). It costs no delay while the spike filter holds records two frames anyway
    # (``serial.Serial.lag``), and a track that starts is still recorded from its first frame (``Links.backfill``).
    confirm_frames: int = 3

    def __post_init__(self) -> None:
        if self.location_norm not in LOCATION_NORMS:
            raise ValueError(f"unknown location_norm {self.location_norm!r}; valid: {', '.join(LOCATION_NORMS)}")
        if not (self.use_appearance or self.use_location):
            raise ValueError("the tracker needs at least one cue: use_appearance or use_location")
        if self.gate_mm <= 0 or self.gate_growth_mm < 0:
            raise ValueError(f"gate_mm must be > 0 and gate_growth_mm >= 0, got {self.gate_mm}, {self.gate_growth_mm}")
        if self.max_missed < 0:
            raise ValueError(f"max_missed must be >= 0, got {self.max_missed}")
        if self.confirm_frames < 1:
            raise ValueError(f"confirm_frames must be >= 1, got {self.confirm_frames}")
        if self.weak_streak < 0:
            raise ValueError(f"weak_streak must be >= 0, got {self.weak_streak}")
        if not 0.0 <= self.momentum <= 1.0:
            raise ValueError(f"momentum must be in [0, 1], got {self.momentum}")


@dataclass(frozen=True)
class Links:
    """How one frame's poses were linked. Rows: the tracks that were candidates (``track_ids``, T); columns:
    the frame's poses (P). Distances in mm, costs unitless.

    ``ids`` (P,): the track id each pose got, ``NO_TRACK`` for a weak pose that continued no track and for a
    pose of a tentative track (``tentative``; ``matched`` and ``created`` name those tracks too) until a later
    frame confirms it (``backfill_ids`` then gives the pose its id). ``backfill``: (track id, frame, pose
    index) of the poses that tracks confirmed in this frame had in earlier frames, while tentative.
    ``location_distance`` (T, P) mm, ``location_cost`` (T, P) the normalised distance, ``appearance_cost``
    (T, P) cosine distance (NaN where a feature is missing;
    None when appearance was not used), ``cost`` (T, P) what the assignment minimised, ``gate`` (T, P) whether
    the pair was allowed, ``gate_mm`` (T,) each track's gate. ``matched`` / ``rejected``: (track id, pose
    index) pairs the assignment kept / proposed beyond the gate; ``created`` / ``retired``: track ids.
    ``view_weights`` (P, V): the per-view weights the poses' features were fused with (None when fused
    elsewhere or not used); ``has_feature`` (P,): whether the pose had an appearance feature.
    """

    frame: int
    ids: np.ndarray  # (P,) int
    track_ids: np.ndarray  # (T,) int
    location_distance: np.ndarray  # (T, P) mm
    location_cost: np.ndarray  # (T, P)
    appearance_cost: np.ndarray | None  # (T, P)
    cost: np.ndarray  # (T, P)
    gate: np.ndarray  # (T, P) bool
    gate_mm: np.ndarray  # (T,) mm
    matched: tuple[tuple[int, int], ...]
    created: tuple[int, ...]
    rejected: tuple[tuple[int, int], ...]
    retired: tuple[int, ...]
    view_weights: np.ndarray | None  # (P, V)
    has_feature: np.ndarray  # (P,) bool
    tentative: tuple[int, ...] = ()  # track ids started this frame as tentative (their poses: no id)
    backfill: tuple[tuple[int, int, int], ...] = ()  # (track id, earlier frame, pose index there)

    def select(self, keep: np.ndarray) -> Links:
        """The same decisions restricted to the poses ``keep`` (P,) bool, pose indices renumbered."""
        new_index = np.cumsum(keep) - 1

        def pairs(items: tuple[tuple[int, int], ...]) -> tuple[tuple[int, int], ...]:
            return tuple((t, int(new_index[c])) for t, c in items if keep[c])

        return replace(
            self,
            ids=self.ids[keep],
            location_distance=self.location_distance[:, keep],
            location_cost=self.location_cost[:, keep],
            appearance_cost=None if self.appearance_cost is None else self.appearance_cost[:, keep],
            cost=self.cost[:, keep],
            gate=self.gate[:, keep],
            matched=pairs(self.matched),
            rejected=pairs(self.rejected),
            view_weights=None if self.view_weights is None else self.view_weights[keep],
            has_feature=self.has_feature[keep],
        )

    def to_json(self) -> dict:
        """A JSON-able dict (arrays as nested lists, NaN -> None)."""

        def arr(a: np.ndarray | None):
            if a is None:
                return None
            a = np.asarray(a)
            if a.dtype == bool or np.issubdtype(a.dtype, np.integer):
                return a.tolist()
            return _nan_to_none(a, 4)

        return {
            "frame": int(self.frame),
            "ids": arr(self.ids),
            "track_ids": arr(self.track_ids),
            "location_distance_mm": arr(self.location_distance),
            "location_cost": arr(self.location_cost),
            "appearance_cost": arr(self.appearance_cost),
            "cost": arr(self.cost),
            "gate": arr(self.gate),
            "gate_mm": arr(self.gate_mm),
            "matched": [list(m) for m in self.matched],
            "created": list(self.created),
            "rejected": [list(r) for r in self.rejected],
            "retired": list(self.retired),
            "tentative": list(self.tentative),
            # Only the ids: the pose indices are another frame's, before its record dropped the untracked poses
            # (that record names the rows it got this way: ``serial.track_frame``'s "backfilled").
            "confirmed": sorted({t for t, _, _ in self.backfill}),
            "view_weights": arr(self.view_weights),
            "has_feature": arr(self.has_feature),
        }


@dataclass
class Track:
    """One tracklet's state: its id, last pose (15, 3) world mm and frame, Re-ID feature (d,) or None."""

    id: int
    pose: np.ndarray  # (J, 3) world mm
    last_frame: int
    feature: np.ndarray | None = None  # (d,) unit
    history: list[int] = field(default_factory=list)  # frames it was matched in
    streak: int = 1  # consecutive frames matched, up to the last one
    confirmed: bool = True  # False: tentative, its poses not yet recorded (``confirm_frames``)
    tentative_poses: list[tuple[int, int]] = field(default_factory=list)  # (frame, pose index) while tentative


class Tracker:
    """Links poses frame by frame (see the module doc). One instance per sequence; frames must increase."""

    def __init__(self, config: TrackerConfig | None = None) -> None:
        self.config = config or TrackerConfig()
        self.active: list[Track] = []
        self.retired: list[Track] = []
        self._next_id = 1
        self._last_frame: int | None = None

    def update(
        self,
        frame: int,
        poses: Poses3D,
        features: np.ndarray | None = None,
        *,
        view_features: np.ndarray | None = None,
        occlusion: Occlusion | None = None,
        may_start: np.ndarray | None = None,
    ) -> Links:
        """Link this frame's poses to the tracks.

        ``features`` (P, d): fused Re-ID features (a zero row: none for that pose). Or ``view_features``
        (P, V, d) sampled per view, fused here with ``occlusion.weights`` when ``config.use_occlusion`` (and
        with equal weights otherwise). ``may_start`` (P,) bool: the strong poses (default: all); the others
        only continue tracks (see the module doc).
        """
        cfg = self.config
        if self._last_frame is not None and frame <= self._last_frame:
            raise ValueError(f"frames must increase: got frame {frame} after {self._last_frame}")
        first = self._last_frame is None
        self._last_frame = frame
        P = len(poses)
        fused, view_weights = self._features(P, features, view_features, occlusion)
        has_feature = np.zeros(P, dtype=bool) if fused is None else np.linalg.norm(fused, axis=1) > 0.5

        tracks = self.active
        T = len(tracks)
        track_ids = np.array([t.id for t in tracks], dtype=np.int64)
        if T and P:
            last = np.stack([t.pose for t in tracks])  # (T, J, 3)
            distance = _capped_distance(last[:, None], poses.joints[None], cfg.gate_mm)  # (T, P) mm
        else:
            distance = np.zeros((T, P))
        gap = np.array([frame - t.last_frame for t in tracks], dtype=np.float64)  # (T,) >= 1
        gate_mm = cfg.gate_mm + cfg.gate_growth_mm * np.maximum(gap - 1, 0)
        gate = distance <= gate_mm[:, None]  # (T, P)
        if cfg.location_norm == "gate":
            location_cost = np.minimum(distance / cfg.gate_mm, 1.0)  # (T, P): 1 at the one-frame gate
        else:
            row_max = distance.max(axis=1, keepdims=True) if P else np.ones((T, 1))
            location_cost = distance / np.where(row_max > 0, row_max, 1.0)  # (T, P): 1 at the farthest pose

        appearance_cost = None
        if cfg.use_appearance:
            appearance_cost = np.full((T, P), np.nan)
            known = [(i, t.feature) for i, t in enumerate(tracks) if t.feature is not None]
            with_feature = [i for i, _ in known]
            if fused is not None and known:
                track_features = np.stack([f for _, f in known])  # (T', d)
                cos = track_features @ fused.T  # (T', P)
                appearance_cost[with_feature] = np.where(has_feature, np.clip(1.0 - cos, 0.0, 2.0), np.nan)
        if appearance_cost is None:
            cost = location_cost.copy()
        elif cfg.use_location:
            cost = np.where(np.isnan(appearance_cost), location_cost, (appearance_cost + location_cost) / 2)
        else:
            cost = np.where(np.isnan(appearance_cost), location_cost, appearance_cost)

        matched: list[tuple[int, int]] = []
        rejected: list[tuple[int, int]] = []
        ids = np.full(P, NO_TRACK, dtype=np.int64)
        matched_rows = np.zeros(T, dtype=bool)
        strong = np.ones(P, dtype=bool) if may_start is None else np.asarray(may_start, dtype=bool)
        if strong.shape != (P,):
            raise ValueError(f"may_start must be (P,) with P = {P}, got {strong.shape}")
        # Round 1: the confirmed tracks against the strong poses, then the tentative ones against the strong poses
        # left (a track that may be a duplicate's never takes a pose from one that is not). Round 2: the tracks
        # left that were matched in each of the last ``weak_streak`` frames against the weak poses: a stale
        # track's grown gate would reach faint ghosts, and a ghost's own track (a few sporadic frames) would live
        # on through them.
        confirmed = np.array([t.confirmed for t in tracks], dtype=bool)
        continuous = (gap == 1) & np.array([t.streak >= cfg.weak_streak for t in tracks], dtype=bool) & confirmed
        # Past the one-frame gate every location costs 1, so two stale tracks whose grown gates both reach a pose
        # tie: the nearer takes it (a tie-break far below any real difference in cost).
        allowed = np.where(gate, cost + 1e-6 * distance / cfg.gate_mm, _FORBIDDEN)
        taken = np.zeros(P, dtype=bool)
        backfill: list[tuple[int, int, int]] = []
        rounds = ((strong, confirmed), (strong, ~confirmed), (~strong, continuous))
        for wanted, eligible in rounds:
            columns = np.flatnonzero(wanted & ~taken)
            rows_left = np.flatnonzero(~matched_rows & eligible)
            if not (len(rows_left) and len(columns)):
                continue
            rows, cols, beyond = _assign(allowed[np.ix_(rows_left, columns)], gate[np.ix_(rows_left, columns)])
            rejected.extend(
                (tracks[r].id, int(c)) for r, c in zip(rows_left[beyond[0]], columns[beyond[1]], strict=True)
            )
            for r, c in zip(rows_left[rows].tolist(), columns[cols].tolist(), strict=True):
                track = tracks[r]
                matched.append((track.id, c))
                matched_rows[r] = taken[c] = True
                track.streak = track.streak + 1 if track.last_frame == frame - 1 else 1
                if not track.confirmed and track.streak >= cfg.confirm_frames:
                    track.confirmed = True
                    backfill.extend((track.id, f, i) for f, i in track.tentative_poses)
                    track.tentative_poses.clear()
                if track.confirmed:
                    ids[c] = track.id
                else:
                    track.tentative_poses.append((frame, c))
                track.pose = poses.joints[c].copy()
                track.last_frame = frame
                track.history.append(frame)
                if fused is not None and has_feature[c]:
                    track.feature = _blend(track.feature, fused[c], cfg.momentum)

        retired: list[int] = []
        still_active: list[Track] = []
        for r, track in enumerate(tracks):
            # A tentative track that misses a frame was a duplicate's or a ghost's: it goes at once.
            if not matched_rows[r] and (frame - track.last_frame > cfg.max_missed or not track.confirmed):
                retired.append(track.id)
                self.retired.append(track)
            else:
                still_active.append(track)
        created: list[int] = []
        tentative: list[int] = []
        # After the first frame a pose no track took may be a duplicate of someone tracked (in a close group, a
        # pose straddling two people) or a ghost: its track is tentative.
        for c in np.flatnonzero(~taken & strong).tolist():
            feature = fused[c].copy() if fused is not None and has_feature[c] else None
            track = Track(
                id=self._next_id,
                pose=poses.joints[c].copy(),
                last_frame=frame,
                feature=feature,
                confirmed=first or cfg.confirm_frames <= 1,
            )
            track.history.append(frame)
            self._next_id += 1
            still_active.append(track)
            created.append(track.id)
            if track.confirmed:
                ids[c] = track.id
            else:
                tentative.append(track.id)
                track.tentative_poses.append((frame, c))
        self.active = still_active

        return Links(
            frame=int(frame),
            ids=ids,
            track_ids=track_ids,
            location_distance=distance,
            location_cost=location_cost,
            appearance_cost=appearance_cost,
            cost=cost,
            gate=gate,
            gate_mm=gate_mm,
            matched=tuple(matched),
            created=tuple(created),
            rejected=tuple(rejected),
            retired=tuple(retired),
            tentative=tuple(tentative),
            backfill=tuple(backfill),
            view_weights=view_weights,
            has_feature=has_feature,
        )

    def revise(self, ids: np.ndarray, joints: np.ndarray) -> None:
        """The last poses of the tracks ``ids`` (P,) are ``joints`` (P, J, 3) world mm after all: a later stage's
        reading of this frame (``continuity.py``) is what the next frame's poses are compared with."""
        by_id = {t.id: t for t in self.active}
        for tid, pose in zip(ids.tolist(), joints, strict=True):
            if tid in by_id:
                by_id[tid].pose = np.array(pose, dtype=np.float64)

    def _features(
        self,
        P: int,
        features: np.ndarray | None,
        view_features: np.ndarray | None,
        occlusion: Occlusion | None,
    ) -> tuple[np.ndarray | None, np.ndarray | None]:
        """The fused features (P, d) this frame uses and the per-view weights they came from."""
        if not self.config.use_appearance:
            return None, None
        if features is not None and view_features is not None:
            raise ValueError("give either fused features or per-view features, not both")
        if view_features is not None:
            view_features = np.asarray(view_features, dtype=np.float32)
            if view_features.shape[0] != P:
                raise ValueError(f"{view_features.shape[0]} per-view features for {P} poses")
            if self.config.use_occlusion and occlusion is not None:
                if occlusion.weights.shape != view_features.shape[:2]:
                    raise ValueError(
                        f"occlusion weights {occlusion.weights.shape} do not match features {view_features.shape[:2]}"
                    )
                weights = occlusion.weights
            else:
                weights = np.ones(view_features.shape[:2])
            return fuse(view_features, weights), weights
        if features is None:
            return None, None
        features = np.asarray(features, dtype=np.float32)
        if features.ndim != 2 or features.shape[0] != P:
            raise ValueError(f"features must be (P, d) with P = {P}, got {features.shape}")
        return features, None


def _capped_distance(a: np.ndarray, b: np.ndarray, gate_mm: float) -> np.ndarray:
    """Mean joint distance (mm) of poses ``a`` (..., J, 3) and ``b`` (..., J, 3), broadcast, each joint counting
    at most twice the gate: a faint person's few wild joints (a limb on another blob) must not push their own
    next pose past the gate while the rest stays put."""
    return np.minimum(np.linalg.norm(a - b, axis=-1), 2 * gate_mm).mean(axis=-1)


def _assign(cost: np.ndarray, gate: np.ndarray) -> tuple[np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray]]:
    """Min-cost matching of tracks (rows) to poses (columns) in which either may stay unmatched: the matrix is
    padded with a "no match" for every track and every pose, each costing half of the dearest pair in the gate
    (half of 1, the location cost at the one-frame gate, at least), so a pair in the gate is always worth
    taking on its own. A plain square assignment must pair as many rows as it can: in a close group, where a
    neighbour stands inside the gate, it took two poor pairs (a track onto the neighbour, the neighbour's track
    onto a pose straddling both) over one good pair and a track left for a frame, and the two swapped ids
    (``voxeltrack bench groups``, seed 0 grouped: 68 per-joint switches from one such frame).

    Returns the matched rows and columns, and the (rows, columns) of the pairs a plain assignment would have
    proposed beyond the gate (what ``Links.rejected`` reports)."""
    R, C = cost.shape
    inside = np.where(gate, cost, -np.inf)
    # A hair over half, so that a pair at the dearest cost in the gate still beats leaving both unmatched.
    unmatched = 0.5 * max(1.0, float(inside.max()) if gate.any() else 1.0) + 1e-3
    padded = np.full((R + C, C + R), _FORBIDDEN)
    padded[:R, :C] = cost
    padded[np.arange(R), C + np.arange(R)] = unmatched  # track r left unmatched
    padded[R + np.arange(C), np.arange(C)] = unmatched  # pose c left unmatched
    padded[R:, C:] = 0.0
    rows, cols = linear_sum_assignment(padded)
    real = (rows < R) & (cols < C)
    rows, cols = rows[real], cols[real]
    ok = gate[rows, cols]
    plain_rows, plain_cols = linear_sum_assignment(cost)
    far = ~gate[plain_rows, plain_cols]
    return rows[ok], cols[ok], (plain_rows[far], plain_cols[far])


def _blend(old: np.ndarray | None, new: np.ndarray, momentum: float) -> np.ndarray:
    """FairMOT's linear blending of a track's feature, renormalised to unit length."""
    if old is None:
        return new.copy()
    mixed = momentum * old + (1.0 - momentum) * new
    norm = np.linalg.norm(mixed)
    return mixed / norm if norm > 1e-8 else new.copy()


def backfill_ids(held: Mapping[int, np.ndarray], links: Links) -> dict[int, np.ndarray]:
    """The ids (P,) of the held frames ``held`` (frame -> its ``Links.ids``, the frames not yet recorded) with
    the poses ``links.backfill`` names given the ids of the tracks this frame confirmed: only the frames that
    change, in increasing order, as new arrays. ``held`` must hold at least the last ``confirm_frames - 1``
    frames before ``links.frame``, where a track confirmed now had its tentative poses."""
    out: dict[int, np.ndarray] = {}
    for tid, frame, index in sorted(links.backfill, key=lambda b: b[1]):
        if frame not in held:
            raise ValueError(f"frame {frame}, which track {tid} claims, is not held (hold confirm_frames - 1 frames)")
        out.setdefault(frame, held[frame].copy())[index] = tid
    return out


def track_sequence(
    frames: Sequence[Poses3D],
    features: Sequence[np.ndarray | None] | None = None,
    config: TrackerConfig | None = None,
    *,
    first_frame: int = 0,
) -> list[Links]:
    """Track a sequence: ``frames[i]`` is frame ``first_frame + i``, ``features[i]`` its fused (P, d). The
    poses of a tentative track that was confirmed later have its id (``backfill_ids``), as a run records them."""
    if features is not None and len(features) != len(frames):
        raise ValueError(f"{len(features)} feature sets for {len(frames)} frames")
    tracker = Tracker(config)
    out: dict[int, Links] = {}
    for i, poses in enumerate(frames):
        links = tracker.update(first_frame + i, poses, None if features is None else features[i])
        for frame, ids in backfill_ids({f: out[f].ids for _, f, _ in links.backfill}, links).items():
            out[frame] = replace(out[frame], ids=ids)
        out[links.frame] = links
    return list(out.values())

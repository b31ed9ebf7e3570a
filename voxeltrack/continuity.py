"""Temporal continuity of tracked poses: a joint this frame's evidence settles weakly may not jump away from
where its track had it well settled.

Each frame's refinement (``refine.py``) solves every joint from the views that agree on it. A joint two views
agree on is the weak case: two rays always meet somewhere, and in a close group the two may be two people's
wrists. On close groups of the Shelf rig (``voxeltrack bench groups``) a joint solved from two views was wrong
(over 100 mm) 28-36% of the time, one from three or more 2-6%; most of the wrong ones had been right a frame
earlier. Frames are independent up to the tracker, so the track's previous pose is the first thing that knows
better. After linking, per tracked pose seen within ``max_gap`` frames:

1. The prediction: the track's last pose moved by the median displacement of all its joints since (the body's
   motion; a few wild joints do not move a median).
2. A joint further than a joint can move (``max_speed_mm_s``) from its prediction, and further than
   ``articulation`` times the median distance from their predictions of the joints both frames settle strongly,
   has jumped: when the well-seen limbs leave the prediction too (frames far apart in time, a fast turn), so
   may the weak ones, and the prediction is no guide. A jumped joint that this frame settles weakly (at most
   ``weak_views`` views) takes the 3D joint of its type triangulated from this frame's candidates
   (``Estimate.joint_points``) nearest the prediction, if one lies within ``snap_mm`` and no other pose holds
   it (``claimed_mm``): the detections support the continuous reading too, it just lost the vote.
3. Otherwise, if the track had it settled strongly (at least ``strong_views``), it is held at its prediction.
   Either way at most ``max_hold`` frames in a row: a real fast motion is never held for long, and a joint
   this frame settles strongly always passes as it is.

The mid-hip is put back between the hips after (the root convention of ``skeleton.py``). Distances in world
mm. The raw joints stay in what the estimator returned; the record says which joints were held or snapped.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from .skeleton import BONE_ENDS, ROOT, J, plausible_bones

_BONE_A, _BONE_B = BONE_ENDS
_MIN_STRONG = 4  # strongly settled joints needed to judge the body's articulation


@dataclass(frozen=True)
class ContinuityConfig:
    """Settings of the continuity stage (module doc). Distances in mm, times in frames of the session."""

    enabled: bool = True
    max_speed_mm_s: float = 2500.0  # a joint relative to its body's motion: 100 mm a frame at 25 fps
    min_jump_mm: float = 60.0  # ... but never a jump under this (high frame rates; triangulation noise)
    snap_mm: float = 100.0
    claimed_mm: float = 50.0
    weak_views: int = 2
    strong_views: int = 3
    max_hold: int = 6
    max_gap: int = 2
    # The prediction is only as good as the body's motion explains the joints: a jump must also exceed this
    # many times the median distance from their predictions of the joints both frames settle strongly (a
    # capture sampled sparsely in time, or a fast turn, moves every limb away from the prediction).
    articulation: float = 3.0

    def __post_init__(self) -> None:
        if self.max_speed_mm_s <= 0 or self.min_jump_mm < 0:
            raise ValueError(f"need max_speed_mm_s > 0, min_jump_mm >= 0: {self.max_speed_mm_s}, {self.min_jump_mm}")
        if self.articulation < 0:
            raise ValueError(f"articulation must be >= 0, got {self.articulation}")
        if self.max_hold < 0 or self.max_gap < 1:
            raise ValueError(f"need max_hold >= 0 and max_gap >= 1, got {self.max_hold}, {self.max_gap}")


@dataclass(frozen=True)
class Continued:
    """One frame's tracked poses after the continuity stage: ``joints`` (P, J, 3) world mm, ``support`` (P, J)
    views behind each joint (a held joint keeps its track's), ``held`` / ``snapped`` (P, J) bool (module doc,
    steps 3 and 2)."""

    joints: np.ndarray
    support: np.ndarray
    held: np.ndarray
    snapped: np.ndarray


@dataclass
class _State:
    frame: int
    joints: np.ndarray  # (J, 3)
    support: np.ndarray  # (J,)
    holds: np.ndarray  # (J,) consecutive frames each joint has been held or snapped


class Continuity:
    """The stage's memory: per track id its last pose. One instance per sequence; frames must increase."""

    def __init__(self, config: ContinuityConfig | None = None, frame_rate: float = 25.0) -> None:
        self.config = config or ContinuityConfig()
        if frame_rate <= 0:
            raise ValueError(f"frame_rate must be > 0, got {frame_rate}")
        self.frame_rate = frame_rate
        self._tracks: dict[int, _State] = {}

    def update(
        self,
        frame: int,
        ids: np.ndarray,
        joints: np.ndarray,
        support: np.ndarray,
        joint_points: Mapping[int, np.ndarray] | None = None,
        *,
        others: np.ndarray | None = None,
    ) -> Continued:
        """Tracked poses ``joints`` (P, J, 3) with track ``ids`` (P,) and ``support`` (P, J) views per joint;
        ``joint_points``: per joint type the frame's 3D joints triangulated from candidates (M, 3). ``others``
        (Q, J, 3): more tracked poses of the frame, as estimated, whose tracks this call leaves alone (a frame's
        poses given an id later, ``serial.track_frame``): their joints claim candidates too."""
        cfg = self.config
        out, sup = joints.astype(np.float64, copy=True), support.astype(np.int64, copy=True)
        held = np.zeros(joints.shape[:2], bool)
        snapped = np.zeros(joints.shape[:2], bool)
        points = joint_points or {}
        extra = np.zeros((0, *joints.shape[1:])) if others is None else others
        for p, tid in enumerate(ids.tolist()):
            last = self._tracks.get(tid)
            holds = np.zeros(joints.shape[1], np.int64)
            if cfg.enabled and last is not None and 0 < frame - last.frame <= cfg.max_gap:
                gap = frame - last.frame
                limit = max(cfg.max_speed_mm_s * gap / self.frame_rate, cfg.min_jump_mm)
                predicted = last.joints + np.median(joints[p] - last.joints, axis=0)
                off = np.linalg.norm(joints[p] - predicted, axis=-1)  # (J,) mm
                strong = (sup[p] >= cfg.strong_views) & (last.support >= cfg.strong_views)
                if strong.sum() >= _MIN_STRONG:
                    limit = max(limit, cfg.articulation * float(np.median(off[strong])))
                jumped = off > limit
                claims = np.concatenate([np.delete(joints, p, axis=0), extra])  # (P - 1 + Q, J, 3), as estimated
                # Only weak readings give way, and none for more than ``max_hold`` frames in a row: a strong one,
                # or a long run of weak ones, is the person moving (the Pose2Sim demo's acrobat at 60 fps).
                weak = jumped & (sup[p] <= cfg.weak_views) & (last.holds < cfg.max_hold)
                for j in np.flatnonzero(weak).tolist():
                    near = _unclaimed_nearest(points.get(j), predicted[j], claims[:, j], cfg)
                    if near is not None:
                        out[p, j], snapped[p, j] = near, True
                        sup[p, j], holds[j] = max(sup[p, j], 2), last.holds[j] + 1
                    elif last.support[j] >= cfg.strong_views:
                        out[p, j], held[p, j] = predicted[j], True
                        sup[p, j], holds[j] = last.support[j], last.holds[j] + 1
                back = _breaks_bones(out[p], joints[p], held[p] | snapped[p])
                out[p, back], sup[p, back], holds[back] = joints[p, back], support[p, back], 0
                held[p, back] = snapped[p, back] = False
                if (held[p] | snapped[p])[[J["l_hip"], J["r_hip"]]].any():
                    out[p, ROOT] = 0.5 * (out[p, J["l_hip"]] + out[p, J["r_hip"]])
            self._tracks[tid] = _State(frame, out[p].copy(), sup[p].copy(), holds)
        # Tracks unseen for longer than the gap are forgotten (their next pose starts afresh).
        self._tracks = {t: s for t, s in self._tracks.items() if frame - s.frame <= cfg.max_gap}
        return Continued(out, sup, held, snapped)


def _breaks_bones(out: np.ndarray, raw: np.ndarray, changed: np.ndarray) -> np.ndarray:
    """(J,) the changed joints of one pose (``out`` (J, 3), ``raw`` as estimated) to put back: those that break
    a bone the raw pose had plausible (``skeleton.BONE_RANGE_MM``). The prediction is a guess, and a limb that
    turns fast (the Pose2Sim demo's acrobat) leaves it behind while the weak reading was right."""
    trial = out.copy()
    back = np.zeros(len(out), bool)
    ok_raw = plausible_bones(raw)
    for j in np.flatnonzero(changed).tolist():
        mine = (j == _BONE_A) | (j == _BONE_B)
        if (ok_raw & ~plausible_bones(trial) & mine).any():
            trial[j], back[j] = raw[j], True
    return back


def _unclaimed_nearest(
    points: np.ndarray | None, target: np.ndarray, others: np.ndarray, cfg: ContinuityConfig
) -> np.ndarray | None:
    """The point of ``points`` (M, 3) nearest ``target`` within ``snap_mm`` that no other pose's joint
    (``others`` (Q, 3)) sits on, or None."""
    if points is None or not len(points):
        return None
    distance = np.linalg.norm(points - target, axis=-1)
    if len(others):
        claimed = np.linalg.norm(points[:, None] - others[None], axis=-1).min(axis=1) < cfg.claimed_mm
        distance = np.where(claimed, np.inf, distance)
    k = int(np.argmin(distance))
    return points[k] if distance[k] <= cfg.snap_mm else None

"""The serial part of the method: tracks, continuity and the spike filter over the frames in order.

``track_frame`` takes each frame's ``FrameEstimate`` (what the per-frame part, ``pipeline.estimate_frame``,
gives, wherever it ran) in frame order, links its poses to the tracks (``tracking.Tracker``), keeps each track's
weakly seen joints continuous (``continuity.Continuity``), takes out the spikes the frames after show
(``despike.py``), and returns the records of the frames now complete. ``Serial`` is what it keeps from frame to
frame.

A frame's record comes ``TrackerConfig.confirm_frames - 1`` frames after the frame itself: a track that starts
tentative is recorded from its first frame once a later frame confirms it (``tracking.py``), so the frames it
may still claim are held back, and ``flush_frames`` gives the last ones at the end of the run; the spike filter
needs ``DespikeConfig.window`` frames after a frame, so a record waits for the larger of the two.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Protocol

import numpy as np

from .continuity import Continuity, ContinuityConfig
from .despike import DespikeConfig, despike
from .io.results import FrameRecord
from .occlusion import Occlusion
from .poses import Poses3D
from .tracking import Links, Tracker, TrackerConfig, backfill_ids
from .tracks import NO_TRACK


class SerialSettings(Protocol):
    """The settings the serial part reads (``pipeline.PipelineConfig`` has them)."""

    @property
    def tracker(self) -> TrackerConfig: ...
    @property
    def continuity(self) -> ContinuityConfig: ...
    @property
    def despike(self) -> DespikeConfig: ...
    @property
    def min_score(self) -> float: ...


@dataclass(frozen=True)
class FrameEstimate:
    """One frame's per-frame work, everything tracking and the viewer need and nothing bigger (no heatmaps, no
    volumes): what a cluster's worker sends back. World mm; P poses (root score >= ``continue_score``), K root
    peaks, N active root voxels (indices into the root space), V views in the rig's camera order."""

    frame: int
    poses: Poses3D
    root_peaks: np.ndarray  # (K, 3) world mm
    root_scores: np.ndarray  # (K,)
    voxel_index: np.ndarray  # (N, 3) int16
    voxel_value: np.ndarray  # (N,) float16, as the results store keeps them
    voxel_joint: np.ndarray  # (N,) uint8
    occlusion: Occlusion  # of the P poses
    view_features: np.ndarray | None  # (P, V, d) appearance sampled at each root, or None
    timings_ms: dict[str, float]
    support: np.ndarray  # (P, J) views behind each joint (``estimate.Estimate.support``)
    supported: np.ndarray  # (P,) bool, False: the refinement found no support (``estimate.Estimate.supported``)
    joint_points: dict[int, np.ndarray]  # per joint type (M, 3) world mm (``estimate.Estimate.joint_points``)


@dataclass
class _Pending:
    """A frame tracked but not yet recorded: a track now tentative may claim its poses when confirmed. ``links``
    covers all the frame's poses (P); ``joints`` (P, J, 3) world mm, ``held`` / ``snapped`` (P, J): the
    continuity stage's reading of the tracked ones; ``backfilled`` (P,): the poses a later frame gave an id."""

    est: FrameEstimate
    links: Links
    joints: np.ndarray
    held: np.ndarray
    snapped: np.ndarray
    backfilled: np.ndarray


@dataclass
class Serial:
    """What the serial part keeps from frame to frame: the tracker, the continuity stage's memory, the frames
    tracked but not yet recorded, by frame number (``track_frame``), and the last ones recorded, as the
    continuity stage left them, for the spike filter's window. ``min_score``: poses from this root score on
    (and supported, ``FrameEstimate.supported``) may start a track."""

    tracker: Tracker
    continuity: Continuity
    despike: DespikeConfig = field(default_factory=DespikeConfig)
    min_score: float = 0.3
    pending: dict[int, _Pending] = field(default_factory=dict)
    recorded: list[_Pending] = field(default_factory=list)

    @classmethod
    def start(cls, cfg: SerialSettings, frame_rate: float) -> Serial:
        return cls(
            Tracker(cfg.tracker),
            Continuity(cfg.continuity, frame_rate),
            cfg.despike.at_frame_rate(frame_rate),
            cfg.min_score,
        )

    @property
    def lag(self) -> int:
        """Frames a record waits after its frame: until no tentative track can claim its poses, and until the
        spike filter has the frames after it."""
        lag = self.tracker.config.confirm_frames - 1
        return max(lag, self.despike.window) if self.despike.enabled else lag


def track_frame(serial: Serial, est: FrameEstimate) -> list[FrameRecord]:
    """The serial part: link one frame's poses to the tracks (frames in order), keep the tracks' weakly seen
    joints continuous, take out the spikes the frames after show (``despike.py``), and return the records of the
    frames now complete, in frame order.

    A track started after the first frame gets no id until ``confirm_frames`` frames running confirm it
    (``tracking.py``: a ghost or a duplicate lives a frame or two); when one does, its poses in the frames before
    are recorded too, under its id, and pass the continuity stage as a track's first frames. So a frame is
    complete, and its record returned, only once no tentative track can claim its poses: ``confirm_frames - 1``
    frames later (``flush_frames`` returns the rest at the end), or ``DespikeConfig.window`` frames when the
    spike filter is on and that is later (``Serial.lag``)."""
    poses = est.poses
    strong = (poses.scores >= serial.min_score) & est.supported
    links = serial.tracker.update(
        est.frame, poses, view_features=est.view_features, occlusion=est.occlusion, may_start=strong
    )
    pending = serial.pending
    for frame, ids in backfill_ids({f: h.links.ids for f, h in pending.items()}, links).items():
        item = pending[frame]
        new, before = ids != item.links.ids, item.links.ids != NO_TRACK
        joints = item.est.poses.joints
        continued = serial.continuity.update(
            frame, ids[new], joints[new], item.est.support[new], item.est.joint_points, others=joints[before]
        )
        item.joints[new], item.held[new], item.snapped[new] = continued.joints, continued.held, continued.snapped
        item.backfilled |= new
        item.links = replace(item.links, ids=ids)
    pending[est.frame] = _continued(serial, est, links)
    return [_recorded(serial, f) for f in sorted(pending) if f <= est.frame - serial.lag]


def flush_frames(serial: Serial) -> list[FrameRecord]:
    """The records of the frames ``track_frame`` still holds, in frame order: the run is over, no track can be
    confirmed any more."""
    return [_recorded(serial, f) for f in sorted(serial.pending)]


def _continued(serial: Serial, est: FrameEstimate, links: Links) -> _Pending:
    """This frame's tracked poses through the continuity stage (the tracker compares the next frame with them)."""
    tracked = links.ids != NO_TRACK
    continued = serial.continuity.update(
        est.frame, links.ids[tracked], est.poses.joints[tracked], est.support[tracked], est.joint_points
    )
    serial.tracker.revise(links.ids[tracked], continued.joints)
    P, J = est.poses.joints.shape[:2]
    joints = est.poses.joints.astype(np.float64, copy=True)
    held, snapped = np.zeros((P, J), bool), np.zeros((P, J), bool)
    joints[tracked], held[tracked], snapped[tracked] = continued.joints, continued.held, continued.snapped
    return _Pending(est, links, joints, held, snapped, backfilled=np.zeros(P, bool))


def _recorded(serial: Serial, frame: int) -> FrameRecord:
    """``frame``'s record, taken from the pending frames, with the spike filter's reading of its tracked poses
    against the same tracks' joints in the frames recorded before it and pending after it."""
    item = serial.pending.pop(frame)
    joints, spikes = item.joints, np.zeros(item.joints.shape[:2], bool)
    cfg = serial.despike
    if cfg.enabled:
        joints = joints.copy()
        before = [r for r in serial.recorded if r.est.frame >= frame - cfg.window]
        after = [serial.pending[f] for f in sorted(serial.pending) if f <= frame + cfg.window]
        weak = item.est.support <= cfg.weak_views  # (P, J)
        for p in np.flatnonzero(item.links.ids != NO_TRACK):
            track = item.links.ids[p]
            spikes[p] = despike(joints[p], _track_joints(before, track), _track_joints(after, track), cfg, weak[p])
        serial.recorded = [*before, item]
    return _record(item, joints, spikes)


def _track_joints(items: Sequence[_Pending], track: int) -> list[np.ndarray]:
    """The joints (J, 3) of ``track``'s pose in each of ``items`` that has one, as the continuity stage left them."""
    return [it.joints[it.links.ids == track][0] for it in items if (it.links.ids == track).any()]


def _record(item: _Pending, joints: np.ndarray, spikes: np.ndarray) -> FrameRecord:
    """A complete frame's record: its tracked poses only (weak poses no track took and tentative tracks that
    died are left out of everything), with ``joints`` (P, J, 3) as the spike filter left them; the joints it
    moved (``spikes`` (P, J)) keep their place before it in the linking record."""
    est = item.est
    tracked = item.links.ids != NO_TRACK
    occ, links = est.occlusion.select(tracked), item.links.select(tracked)
    return FrameRecord(
        frame=est.frame,
        poses=Poses3D(joints=joints[tracked], scores=est.poses.scores[tracked]),
        track_ids=links.ids,
        root_peaks=est.root_peaks,
        root_scores=est.root_scores,
        voxel_index=est.voxel_index,
        voxel_value=est.voxel_value,
        voxel_joint=est.voxel_joint,
        occlusion_weights=occ.weights,
        occlusion_boxes=occ.boxes,
        occlusion_depth=occ.depth,
        linking={
            **links.to_json(),
            "held": [np.flatnonzero(h).tolist() for h in item.held[tracked]],
            "snapped": [np.flatnonzero(s).tolist() for s in item.snapped[tracked]],
            "backfilled": np.flatnonzero(item.backfilled[tracked]).tolist(),
            "despiked": [np.flatnonzero(s).tolist() for s in spikes[tracked]],
            "despiked_from": [
                np.round(j[s], 1).tolist() for j, s in zip(item.joints[tracked], spikes[tracked], strict=True)
            ],
            "timings_ms": {k: round(v, 2) for k, v in est.timings_ms.items()},
        },
    )

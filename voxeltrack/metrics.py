"""Evaluation: PCP3D (Shelf/Campus), AP_K / recall / MPJPE (Panoptic), per-joint CLEAR MOT / IDF1 (tracking).

All distances are mm; all scores are fractions in [0, 1] (tables multiply by 100). The 3D estimation metrics
follow VoxelPose's evaluation code rule for rule (``lib/dataset/shelf.py`` and ``panoptic.py`` ``evaluate``);
where this module departs from it, the docstring says so. The tracking metrics are the paper's: CLEAR MOT run
for each of the 15 joints independently, a predicted joint matching a true one within 150 mm; MOTA and IDF1
averaged over joints, ID switches summed. They reproduce motmetrics 1.4.0 event for event (tests hold them
equal) without its pandas overhead.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from .skeleton import J

# ------------------------------------------------------------------------------------------------------------
# PCP3D, the Shelf/Campus protocol

SHELF_JOINTS: tuple[str, ...] = (
    "r_ankle", "r_knee", "r_hip", "l_hip", "l_knee", "l_ankle", "r_wrist", "r_elbow", "r_shoulder",
    "l_shoulder", "l_elbow", "l_wrist", "bottom_head", "top_head",
)  # fmt: skip
# The nine limbs VoxelPose scores directly; the tenth is mid-hip (mean of the hips) to bottom_head.
SHELF_LIMBS: tuple[tuple[int, int], ...] = (
    (0, 1),
    (1, 2),
    (3, 4),
    (4, 5),
    (6, 7),
    (7, 8),
    (9, 10),
    (10, 11),
    (12, 13),
)
SHELF_BONE_GROUPS: dict[str, tuple[int, ...]] = {
    "head": (8,), "torso": (9,), "upper_arms": (5, 6), "lower_arms": (4, 7), "upper_legs": (1, 2),
    "lower_legs": (0, 3),
}  # fmt: skip
_PAPER_TO_SHELF = tuple(J[n] for n in SHELF_JOINTS[:12])  # the twelve limb joints have the same names


def paper15_to_shelf14(poses: np.ndarray) -> np.ndarray:
    """The paper's 15 joints (..., 15, 3) -> Shelf/Campus's 14 (..., 14, 3), world z up, mm.

    The twelve limb joints map one to one. The head follows VoxelPose's ``coco2shelf3D`` with what our joint
    set has: its shoulder midpoint is our neck, and its head centre (the ears' midpoint, which we lack) is
    our nose. Its two terms then read ``bottom = neck + 0.5 (nose - neck)`` (both terms agree) and
    ``top = 0.75 [neck + (0.75, 0.75, 1.5) * (nose - neck)] + 0.25 [neck + 1.5 (nose - neck)]``, i.e.
    ``top = neck + (0.9375, 0.9375, 1.5) * (nose - neck)``, the per-axis factors assuming z is up.
    """
    poses = np.asarray(poses, dtype=np.float64)
    out = np.zeros((*poses.shape[:-2], 14, 3))
    out[..., :12, :] = poses[..., _PAPER_TO_SHELF, :]
    neck, nose = poses[..., J["neck"], :], poses[..., J["nose"], :]
    out[..., 12, :] = neck + 0.5 * (nose - neck)
    out[..., 13, :] = neck + np.array([0.9375, 0.9375, 1.5]) * (nose - neck)
    return out


def load_actors_gt(path) -> np.ndarray:
    """Shelf/Campus ground truth ``actorsGT.mat`` or ``.npy`` -> (A, T, 14, 3) mm; NaN: the actor is absent.

    The ``.mat`` holds ``actor3D``, an (A, T) cell array of 14x3 metres (empty when absent); the ``.npy`` an
    (A, T, 14, 3) array of metres.
    """
    from pathlib import Path

    from .errors import VoxelTrackError

    path = Path(path)
    try:
        if path.suffix == ".npy":
            data = np.load(path, allow_pickle=False).astype(np.float64)
            if data.ndim != 4 or data.shape[2:] != (14, 3):
                raise VoxelTrackError(path, f"expected an (actors, frames, 14, 3) array, got {data.shape}")
            return data * 1000.0
        import scipy.io

        cells = scipy.io.loadmat(path)["actor3D"]
    except (OSError, KeyError, ValueError) as error:
        if isinstance(error, VoxelTrackError):
            raise
        raise VoxelTrackError(path, f"cannot read Shelf/Campus ground truth: {error}") from None
    cells = np.array(np.array(cells.tolist(), dtype=object).tolist(), dtype=object).squeeze()  # (A, T)
    A, T = cells.shape
    out = np.full((A, T, 14, 3), np.nan)
    for a in range(A):
        for t in range(T):
            pose = np.asarray(cells[a, t], dtype=np.float64)
            if pose.size:
                out[a, t] = pose.reshape(14, 3) * 1000.0
    return out


@dataclass(frozen=True)
class PCP3DResult:
    """``per_actor`` (A,) PCP of each actor (NaN for an actor never present), ``average`` the mean over actors
    1-3 (the protocol's), ``per_bone_group`` name -> (A,), ``recall_500`` the share of true poses whose
    nearest prediction has a mean joint error under 500 mm."""

    per_actor: np.ndarray
    average: float
    per_bone_group: dict[str, np.ndarray]
    recall_500: float


def pcp3d(
    gt_actors: np.ndarray,
    predictions: Sequence[np.ndarray],
    *,
    alpha: float = 0.5,
    recall_threshold: float = 500.0,
) -> PCP3DResult:
    """PCP3D of predictions against Shelf/Campus ground truth.

    ``gt_actors`` (A, T, 14, 3) mm (NaN: absent, see ``load_actors_gt``); ``predictions[t]`` (P, 15, 3) in the
    paper's joints (converted by ``paper15_to_shelf14``) or (P, 14, 3) already in Shelf's. Per true pose the
    prediction with the least mean joint error is taken; a limb is correct when the mean of its two endpoint
    errors is at most ``alpha`` times its true length; ten limbs, the tenth mid-hip -> bottom_head.
    Departures from VoxelPose: an actor never present gets NaN (VoxelPose's 0 would pull the average down on
    subsets), and a frame without predictions scores all its limbs wrong (VoxelPose would crash).
    """
    gt_actors = np.asarray(gt_actors, dtype=np.float64)
    A, T = gt_actors.shape[:2]
    if len(predictions) != T:
        raise ValueError(f"{len(predictions)} prediction frames for {T} ground-truth frames")
    correct = np.zeros((A, 10))
    total = np.zeros(A)
    matched = 0
    counted = 0
    for t in range(T):
        pred = np.asarray(predictions[t], dtype=np.float64)
        if pred.size and pred.shape[-2] == 15:
            pred = paper15_to_shelf14(pred)
        pred = pred.reshape(-1, 14, 3)
        for a in range(A):
            gt = gt_actors[a, t]
            if np.isnan(gt).any():
                continue
            counted += 1
            total[a] += 10
            if len(pred) == 0:
                continue
            mpjpe = np.linalg.norm(pred - gt, axis=-1).mean(axis=-1)  # (P,)
            mpjpe = np.where(np.isnan(mpjpe), np.inf, mpjpe)  # a prediction with NaN joints matches nothing
            best = pred[int(np.argmin(mpjpe))]
            matched += int(mpjpe.min() < recall_threshold)
            starts = [s for s, _ in SHELF_LIMBS] + [-1]
            ends = [e for _, e in SHELF_LIMBS] + [12]
            gt_pts = np.concatenate([gt, ((gt[2] + gt[3]) / 2)[None]])  # index -1: mid-hip
            pr_pts = np.concatenate([best, ((best[2] + best[3]) / 2)[None]])
            error = np.linalg.norm(pr_pts - gt_pts, axis=-1)  # (15,)
            length = np.linalg.norm(gt_pts[starts] - gt_pts[ends], axis=-1)  # (10,)
            correct[a] += (error[starts] + error[ends]) / 2.0 <= alpha * length
    with np.errstate(invalid="ignore", divide="ignore"):
        per_actor = np.where(total > 0, correct.sum(axis=1) / total, np.nan)
        groups = {
            name: np.where(total > 0, correct[:, list(bones)].sum(axis=1) / (total / 10 * len(bones)), np.nan)
            for name, bones in SHELF_BONE_GROUPS.items()
        }
    first = per_actor[:3]
    average = float(np.nanmean(first)) if np.isfinite(first).any() else float("nan")
    return PCP3DResult(
        per_actor=per_actor,
        average=average,
        per_bone_group=groups,
        recall_500=matched / counted if counted else float("nan"),
    )


# ------------------------------------------------------------------------------------------------------------
# AP_K, recall and MPJPE, the Panoptic protocol


@dataclass(frozen=True)
class APResult:
    """``ap[K]`` and ``recall[K]`` per MPJPE threshold K (mm), ``recall_500`` and ``mpjpe`` (mm, over unique
    true poses matched under 500 mm; inf when none)."""

    ap: dict[int, float]
    recall: dict[int, float]
    recall_500: float
    mpjpe: float


def ap_mpjpe(
    predictions: Sequence[np.ndarray],
    scores: Sequence[np.ndarray],
    gts: Sequence[np.ndarray],
    *,
    gt_visible: Sequence[np.ndarray] | None = None,
    thresholds: Sequence[int] = (25, 50, 75, 100, 125, 150),
) -> APResult:
    """VoxelPose's Panoptic evaluation: ``predictions[t]`` (P, 15, 3) mm with ``scores[t]`` (P,), ``gts[t]``
    (G, 15, 3) mm with optional ``gt_visible[t]`` (G, 15) bool (the joints an error is taken over).

    Each prediction takes the true pose of least MPJPE; frames without true poses are skipped (their
    predictions are not false positives, as in VoxelPose); predictions are ranked by score (stable); at
    threshold K a prediction is a true positive when its MPJPE < K and its true pose is not yet claimed; AP is
    the area under the monotone (VOC-style) precision-recall curve.
    """
    if not len(predictions) == len(scores) == len(gts):
        raise ValueError(f"{len(predictions)} prediction, {len(scores)} score and {len(gts)} ground-truth frames")
    errors: list[float] = []
    order_scores: list[float] = []
    gt_ids: list[int] = []
    total_gt = 0
    for t, gt in enumerate(gts):
        gt = np.asarray(gt, dtype=np.float64).reshape(-1, 15, 3)
        if len(gt) == 0:
            continue
        vis = np.ones(gt.shape[:2], dtype=bool) if gt_visible is None else np.asarray(gt_visible[t], dtype=bool)
        pred = np.asarray(predictions[t], dtype=np.float64).reshape(-1, 15, 3)
        for pose, score in zip(pred, np.asarray(scores[t], dtype=np.float64).reshape(-1), strict=True):
            per_joint = np.linalg.norm(pose[None] - gt, axis=-1)  # (G, 15)
            mpjpe = np.array([per_joint[g][vis[g]].mean() for g in range(len(gt))])
            errors.append(float(mpjpe.min()))
            order_scores.append(float(score))
            gt_ids.append(total_gt + int(np.argmin(mpjpe)))
        total_gt += len(gt)
    order = np.argsort(-np.asarray(order_scores), kind="stable")
    err = np.asarray(errors)[order] if errors else np.zeros(0)
    ids = np.asarray(gt_ids, dtype=np.int64)[order] if gt_ids else np.zeros(0, dtype=np.int64)
    ap, recall = {}, {}
    for k in thresholds:
        ap[int(k)], recall[int(k)] = _ap_at(err, ids, total_gt, float(k))
    first = _first_claims(err, ids, 500.0)
    mean_error = float(err[first].mean()) if first.any() else float("inf")
    recall_500 = len(np.unique(ids[err < 500.0])) / total_gt if total_gt else float("nan")
    return APResult(ap=ap, recall=recall, recall_500=recall_500, mpjpe=mean_error)


def _first_claims(err: np.ndarray, ids: np.ndarray, threshold: float) -> np.ndarray:
    """(N,) bool: ranked predictions under the threshold whose true pose no earlier one has claimed."""
    claimed: set[int] = set()
    out = np.zeros(len(err), dtype=bool)
    for i in range(len(err)):
        if err[i] < threshold and int(ids[i]) not in claimed:
            out[i] = True
            claimed.add(int(ids[i]))
    return out


def _ap_at(err: np.ndarray, ids: np.ndarray, total_gt: int, threshold: float) -> tuple[float, float]:
    """VoxelPose's ``_eval_list_to_ap`` on score-ranked errors: (AP, final recall)."""
    n = len(err)
    if n == 0:
        return 0.0, 0.0
    tp = _first_claims(err, ids, threshold).astype(np.float64)
    fp = 1.0 - tp
    tp, fp = np.cumsum(tp), np.cumsum(fp)
    recall = tp / (total_gt + 1e-5)
    precision = tp / (tp + fp + 1e-5)
    precision = np.maximum.accumulate(precision[::-1])[::-1]  # the monotone envelope, as VoxelPose's loop
    precision = np.concatenate(([0.0], precision, [0.0]))
    recall = np.concatenate(([0.0], recall, [1.0]))
    index = np.flatnonzero(recall[1:] != recall[:-1])
    return float(np.sum((recall[index + 1] - recall[index]) * precision[index + 1])), float(recall[-2])


# ------------------------------------------------------------------------------------------------------------
# Tracking: CLEAR MOT and IDF1 per joint


@dataclass(frozen=True)
class TrackingScores:
    """MOTA and IDF1 averaged over joints, ID switches summed over joints; per-joint arrays (J,) beside."""

    mota: float
    idf1: float
    id_switches: int
    per_joint_mota: np.ndarray
    per_joint_idf1: np.ndarray
    per_joint_switches: np.ndarray
    misses: int  # summed over joints
    false_positives: int
    num_objects: int


def tracking_scores(
    gt_ids: Sequence[np.ndarray],
    gt_joints: Sequence[np.ndarray],
    pred_ids: Sequence[np.ndarray],
    pred_joints: Sequence[np.ndarray],
    *,
    threshold_mm: float = 150.0,
) -> TrackingScores:
    """Per-joint CLEAR MOT over a sequence. Frame t: true ids (G,) and joints (G, J, 3) mm, predicted ids (P,)
    and joints (P, J, 3) mm. A true joint with NaN coordinates is absent in that frame (for that joint only).
    A predicted and a true joint may match when at most ``threshold_mm`` apart (the paper's half head size).
    """
    T = len(gt_ids)
    if not len(gt_joints) == len(pred_ids) == len(pred_joints) == T:
        raise ValueError("ground truth and predictions must cover the same frames")
    first = next((np.asarray(j) for j in list(gt_joints) + list(pred_joints) if np.size(j)), None)
    num_joints = 15 if first is None else first.shape[-2]
    states = [_ClearMot() for _ in range(num_joints)]
    for t in range(T):
        g_ids = np.asarray(gt_ids[t]).reshape(-1)
        p_ids = np.asarray(pred_ids[t]).reshape(-1)
        g = np.asarray(gt_joints[t], dtype=np.float64).reshape(len(g_ids), num_joints, 3)
        p = np.asarray(pred_joints[t], dtype=np.float64).reshape(len(p_ids), num_joints, 3)
        d = np.linalg.norm(g[:, None] - p[None], axis=-1)  # (G, P, J) mm
        d[d > threshold_mm] = np.nan
        present = np.asarray(~np.isnan(g).any(axis=-1))  # (G, J)
        for j, state in enumerate(states):
            keep = present[:, j]
            state.update(t, g_ids[keep], p_ids, d[keep, :, j])
    motas = np.array([s.mota for s in states])
    idf1s = np.array([s.idf1() for s in states])
    switches = np.array([s.switches for s in states])
    return TrackingScores(
        mota=float(motas.mean()),
        idf1=float(idf1s.mean()),
        id_switches=int(switches.sum()),
        per_joint_mota=motas,
        per_joint_idf1=idf1s,
        per_joint_switches=switches,
        misses=int(sum(s.misses for s in states)),
        false_positives=int(sum(s.false_positives for s in states)),
        num_objects=int(sum(s.num_objects for s in states)),
    )


def _expensive_edges(costs: np.ndarray) -> np.ndarray:
    """motmetrics' ``add_expensive_edges``: NaN -> a constant too large for any optimal solution to use."""
    valid = np.isfinite(costs)
    if valid.all():
        return costs.copy()
    if not valid.any():
        return np.zeros_like(costs)
    c = np.abs(costs[valid]).max() + 1
    return np.where(valid, costs, 2 * min(costs.shape) * c + 1)


class _ClearMot:
    """One joint's CLEAR MOT state, the MOTAccumulator's rules: keep last frame's matches that are still
    within the threshold, assign the rest by min total distance, and count a switch when a true id that was
    ever matched gets another hypothesis than its last."""

    def __init__(self) -> None:
        self.match_of: dict = {}  # true id -> hypothesis id of its last match
        self.num_objects = 0
        self.num_predictions = 0
        self.misses = 0
        self.false_positives = 0
        self.switches = 0
        self.frames_o: dict = {}  # true id -> frames present
        self.frames_h: dict = {}  # hypothesis id -> frames present
        self.pair_hits: dict = {}  # (true id, hypothesis id) -> frames within the threshold

    def update(self, frame: int, oids: np.ndarray, hids: np.ndarray, dists: np.ndarray) -> None:
        no, nh = len(oids), len(hids)
        self.num_objects += no
        self.num_predictions += nh
        for o in oids.tolist():
            self.frames_o[o] = self.frames_o.get(o, 0) + 1
        for h in hids.tolist():
            self.frames_h[h] = self.frames_h.get(h, 0) + 1
        for i, j in zip(*np.nonzero(np.isfinite(dists)), strict=True):
            key = (oids[i].item(), hids[j].item())
            self.pair_hits[key] = self.pair_hits.get(key, 0) + 1
        o_done = np.zeros(no, dtype=bool)
        h_done = np.zeros(nh, dtype=bool)
        if no and nh:
            dists = dists.copy()
            hid_list = hids.tolist()
            for i, o in enumerate(oids.tolist()):  # 1. last frame's matches, where still close enough
                if o not in self.match_of:
                    continue
                js = [j for j, h in enumerate(hid_list) if h == self.match_of[o] and not h_done[j]]
                if js and np.isfinite(dists[i, js[0]]):
                    o_done[i] = h_done[js[0]] = True
            dists[o_done, :] = np.nan
            dists[:, h_done] = np.nan
            rows, cols = linear_sum_assignment(_expensive_edges(dists))  # 2. the rest by min total distance
            for i, j in zip(rows.tolist(), cols.tolist(), strict=True):
                if not np.isfinite(dists[i, j]):
                    continue
                o, h = oids[i].item(), hids[j].item()
                if o in self.match_of and self.match_of[o] != h:
                    self.switches += 1
                self.match_of[o] = h
                o_done[i] = h_done[j] = True
        self.misses += int((~o_done).sum())
        self.false_positives += int((~h_done).sum())

    @property
    def mota(self) -> float:
        if self.num_objects == 0:
            return float("nan")
        return 1.0 - (self.misses + self.switches + self.false_positives) / self.num_objects

    def idf1(self) -> float:
        """2 IDTP / (objects + predictions); IDTP: the best one-to-one pairing of true and predicted ids."""
        total = self.num_objects + self.num_predictions
        if total == 0:
            return float("nan")
        if not self.pair_hits:
            return 0.0
        o_index = {o: i for i, o in enumerate(self.frames_o)}
        h_index = {h: i for i, h in enumerate(self.frames_h)}
        hits = np.zeros((len(o_index), len(h_index)))
        for (o, h), n in self.pair_hits.items():
            hits[o_index[o], h_index[h]] = n
        rows, cols = linear_sum_assignment(hits, maximize=True)
        return 2.0 * hits[rows, cols].sum() / total

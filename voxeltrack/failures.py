"""Where 3D estimates fail, beside MPJPE and AP: error tails, which joints carry the mean, joints that land on a
neighbour, duplicate and ghost poses.

All distances are mm. Per frame, predictions and true poses are paired one to one by least total MPJPE
(Hungarian), a pair counting as a match when its MPJPE is under ``match_mm``. Over the matched pairs:

- joint error tails: median, 90th percentile and share of joints over 100 mm; the mean per joint type;
- cross-person confusion: the share of matched joints that lie nearer another true person's same joint than
  their own person's (a wrist estimate on the neighbour's wrist), counted in frames with two or more people.

Predictions left unmatched are duplicates when their MPJPE to the nearest true pose is under ``duplicate_mm``
(a second pose on someone already found), ghosts otherwise (a pose where nobody is). Both rates, and the misses
(true poses left unmatched), are per true pose.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from .metrics import paper15_to_shelf14, pcp3d
from .skeleton import NUM_JOINTS


@dataclass(frozen=True)
class FailureScores:
    """Error tails over matched joints (mm), per-joint-type means (15,) mm, and rates as fractions."""

    median: float
    p90: float
    over_100: float  # share of matched joints more than 100 mm off
    per_joint_mean: np.ndarray  # (15,) mm, paper joint order
    confusion: float  # share of matched joints nearer another true person's same joint
    duplicates: float  # unmatched predictions near a true person, per true pose
    ghosts: float  # unmatched predictions far from every true person, per true pose
    misses: float  # true poses without a match, per true pose
    num_true: int
    num_predicted: int


def match_poses(pred: np.ndarray, gt: np.ndarray, *, match_mm: float = 500.0) -> list[tuple[int, int]]:
    """One-to-one (prediction, true pose) pairs of least total MPJPE with MPJPE < ``match_mm``.
    pred (P, J, 3), gt (G, J, 3) mm; NaN joints are left out of a pair's mean."""
    if len(pred) == 0 or len(gt) == 0:
        return []
    cost = _mpjpe_matrix(pred, gt)  # (P, G)
    # linear_sum_assignment refuses inf: forbidden pairs get a finite cost above any allowed one.
    big = 1e9
    rows, cols = linear_sum_assignment(np.where(cost < match_mm, cost, big))
    return [(int(p), int(g)) for p, g in zip(rows, cols, strict=True) if cost[p, g] < match_mm]


def _mpjpe_matrix(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """(P, G) MPJPE mm over the joints both poses have; inf where they share none."""
    d = np.linalg.norm(pred[:, None] - gt[None], axis=-1)  # (P, G, J)
    valid = ~np.isnan(d)
    total = np.where(valid, d, 0.0).sum(axis=-1)
    count = valid.sum(axis=-1)
    return np.where(count > 0, total / np.maximum(count, 1), np.inf)


def failure_scores(
    predictions: Sequence[np.ndarray],
    gts: Sequence[np.ndarray],
    *,
    match_mm: float = 500.0,
    duplicate_mm: float = 500.0,
) -> FailureScores:
    """Scores over frames: ``predictions[t]`` (P, 15, 3), ``gts[t]`` (G, 15, 3), world mm."""
    if len(predictions) != len(gts):
        raise ValueError(f"{len(predictions)} prediction frames for {len(gts)} ground-truth frames")
    errors: list[np.ndarray] = []  # (M, 15) per matched pair
    confused: list[np.ndarray] = []  # (M', 15) bool, pairs in frames with 2+ people
    duplicates = ghosts = misses = num_true = num_pred = 0
    for pred, gt in zip(predictions, gts, strict=True):
        pred = np.asarray(pred, dtype=np.float64).reshape(-1, NUM_JOINTS, 3)
        gt = np.asarray(gt, dtype=np.float64).reshape(-1, NUM_JOINTS, 3)
        num_true += len(gt)
        num_pred += len(pred)
        pairs = match_poses(pred, gt, match_mm=match_mm)
        misses += len(gt) - len(pairs)
        matched = {p for p, _ in pairs}
        for p, g in pairs:
            own = np.linalg.norm(pred[p] - gt[g], axis=-1)  # (15,)
            errors.append(own)
            if len(gt) > 1:
                others = np.linalg.norm(pred[p][None] - np.delete(gt, g, axis=0), axis=-1)  # (G-1, 15)
                confused.append(others.min(axis=0) < own)
        if len(gt):
            nearest = _mpjpe_matrix(pred, gt).min(axis=1) if len(pred) else np.zeros(0)
            for p in range(len(pred)):
                if p not in matched:
                    duplicates += int(nearest[p] < duplicate_mm)
                    ghosts += int(nearest[p] >= duplicate_mm)
        else:
            ghosts += len(pred)
    e = np.concatenate(errors) if errors else np.zeros(0)
    e = e[np.isfinite(e)]
    per_joint = np.full(NUM_JOINTS, np.nan)
    if errors:
        stacked = np.stack(errors)
        seen = np.isfinite(stacked).sum(axis=0)
        per_joint = np.where(
            seen > 0, np.where(np.isfinite(stacked), stacked, 0.0).sum(axis=0) / np.maximum(seen, 1), np.nan
        )
    n = max(num_true, 1)
    return FailureScores(
        median=float(np.median(e)) if e.size else float("nan"),
        p90=float(np.percentile(e, 90)) if e.size else float("nan"),
        over_100=float((e > 100.0).mean()) if e.size else float("nan"),
        per_joint_mean=per_joint,
        confusion=float(np.concatenate(confused).mean()) if confused else float("nan"),
        duplicates=duplicates / n,
        ghosts=ghosts / n,
        misses=misses / n,
        num_true=num_true,
        num_predicted=num_pred,
    )


def pcp_all(predictions: Sequence[np.ndarray], gts: Sequence[np.ndarray]) -> float:
    """PCP3D by the Shelf/Campus protocol with every true pose its own actor (the mean over all of them):
    each true pose scored against its best prediction, a frame without one scoring all its limbs wrong."""
    count = sum(len(g) for g in gts)
    if count == 0:
        return float("nan")
    actors = np.full((count, len(gts), 14, 3), np.nan)
    a = 0
    for t, g in enumerate(gts):
        for pose in np.asarray(g).reshape(-1, NUM_JOINTS, 3):
            actors[a, t] = paper15_to_shelf14(pose[None])[0]
            a += 1
    return float(np.nanmean(pcp3d(actors, [np.nan_to_num(p, nan=1e9) for p in predictions]).per_actor))

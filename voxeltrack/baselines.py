"""A reference on the same detections: associate grouped 2D people across views, then triangulate them.

No learning and no volume: every detected 2D person (a ``FrameDetections.people`` row) becomes a set of rays
(pixels undistorted, from the camera centre); two people in two views are the same person when their joints'
rays pass close to each other (the median over the joints both detected of the closest distance between
their rays, in pixels at the joint's depth: an epipolar distance). People are clustered greedily from the
closest pair up, at most one 2D person per view in a cluster and every pair of a cluster within the gate on
average. Each cluster seen in two or more views is triangulated joint by joint by score-weighted DLT,
dropping the view of worst reprojection error while it exceeds ``outlier_px`` and three or more views remain;
a view whose arm or leg fits the other side better is swapped back first. It needs the grouping; ungrouped
candidates are outside its reach. Known weakness: on a wide court with ten people, wrong pairs can be as close
as true ones (people along each other's epipolar lines), so clusters split or mix there.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .camera import Camera
from .io.detections import FrameDetections
from .poses import Poses3D
from .skeleton import BONES, FLIP, NUM_JOINTS, J
from .triangulation import masked_median, normalised, projections

# The joints of an arm and a leg, left then right.
_SIDE_GROUPS = tuple(
    ([J[f"l_{n}"] for n in names], [J[f"r_{n}"] for n in names])
    for names in (("shoulder", "elbow", "wrist"), ("hip", "knee", "ankle"))
)


@dataclass(frozen=True)
class TriangulationConfig:
    gate_px: float = 40.0  # epipolar distance (px of a 1920-wide image) under which two 2D people are one person
    min_score: float = 0.1  # keypoints scored below are not used
    min_common: int = 3  # joints two 2D people must share to be compared
    outlier_px: float = 40.0  # reprojection error (px of a 1920-wide image) beyond which a view is dropped


@dataclass(frozen=True)
class _Person2D:
    view: int
    origin: np.ndarray  # (3,) camera centre, world mm
    focal: float  # px of a 1920-wide image
    rays: np.ndarray  # (15, 3) unit directions, world
    normalized: np.ndarray  # (15, 2) undistorted normalised image coordinates
    score: np.ndarray  # (15,) 0 where not used


def _people_2d(cameras: Sequence[Camera], views: Sequence[FrameDetections], cfg: TriangulationConfig):
    out = []
    for v, (cam, fd) in enumerate(zip(cameras, views, strict=True)):
        for row in fd.people:
            xy = normalised(cam, row[:, :2])
            d = np.concatenate([xy, np.ones((len(xy), 1))], axis=1) @ cam.R  # R^T [x, y, 1]: world directions
            d /= np.linalg.norm(d, axis=1, keepdims=True)
            score = np.where(row[:, 2] >= cfg.min_score, row[:, 2], 0.0)
            out.append(_Person2D(v, cam.center, float(cam.K[0, 0]) * 1920.0 / cam.image_size[0], d, xy, score))
    return out


def _ray_distances(people: list[_Person2D], min_common: int) -> np.ndarray:
    """(n, n) epipolar distances between 2D people, inf within a view: for each pair the median over the joints
    both have of the closest distance between their rays, as pixels of a 1920-wide image at the joint's depth in
    each view (mean of the two), so that it means the same near and far from the cameras. inf when they share
    too few joints or the points lie behind a camera. All pairs at once: a loop over pairs cost 75 ms a frame
    of four people in five views, more than the rest of the refinement that asks for it."""
    n = len(people)
    dist = np.full((n, n), np.inf)
    view = np.array([p.view for p in people])
    i, k = np.triu_indices(n, 1)
    i, k = i[view[i] != view[k]], k[view[i] != view[k]]
    if not len(i):
        return dist
    rays = np.stack([p.rays for p in people])  # (n, J, 3) unit
    origin = np.stack([p.origin for p in people])  # (n, 3)
    focal = np.array([p.focal for p in people])
    used = np.stack([p.score > 0 for p in people])  # (n, J)
    da, db = rays[i], rays[k]  # (M, J, 3)
    w0 = (origin[i] - origin[k])[:, None]  # (M, 1, 3)
    c = np.einsum("mjd,mjd->mj", da, db)
    denom = 1.0 - c * c
    common = used[i] & used[k]
    ok = common & (denom > 1e-9)  # parallel rays say nothing about depth
    with np.errstate(divide="ignore", invalid="ignore"):
        d, e = np.einsum("mjd,mjd->mj", da, w0), np.einsum("mjd,mjd->mj", db, w0)
        s = (c * e - d) / denom  # depth along a's ray, mm
        t = (e - c * d) / denom  # ... along b's
        gap = np.linalg.norm((origin[i, None] + s[..., None] * da) - (origin[k, None] + t[..., None] * db), axis=-1)
        px = 0.5 * gap * (focal[i, None] / np.abs(s) + focal[k, None] / np.abs(t))
    enough = (common.sum(1) >= min_common) & (ok.sum(1) >= min_common)
    good = enough & (masked_median(s, ok) > 0) & (masked_median(t, ok) > 0)
    dist[i, k] = dist[k, i] = np.where(good, masked_median(px, ok), np.inf)
    return dist


def _cluster(people: list[_Person2D], cfg: TriangulationConfig) -> list[list[int]]:
    n = len(people)
    dist = _ray_distances(people, cfg.min_common)
    cluster_of = list(range(n))
    members: dict[int, list[int]] = {i: [i] for i in range(n)}
    order = np.dstack(np.unravel_index(np.argsort(dist, axis=None), dist.shape))[0]
    for i, k in order:
        if dist[i, k] >= cfg.gate_px:
            break
        a, b = cluster_of[i], cluster_of[k]
        if a == b or {people[m].view for m in members[a]} & {people[m].view for m in members[b]}:
            continue
        cross = dist[np.ix_(members[a], members[b])]
        if np.mean(cross[np.isfinite(cross)]) >= cfg.gate_px:
            continue
        for m in members[b]:
            cluster_of[m] = a
        members[a] += members.pop(b)
    return [m for m in members.values() if len({people[i].view for i in m}) >= 2]


def _weighted_dlt(P: np.ndarray, xy: np.ndarray, w: np.ndarray) -> np.ndarray:
    """P (V, 3, 4) normalised projections, xy (V, J, 2), weights w (V, J) -> (J, 3); NaN under two views.
    The same rows as ``triangulation.dlt``, solved by SVD rather than by the eigenvectors of A^T A: the
    reference keeps the more precise solve (the two differ by up to about 0.01 mm on the court)."""
    rows = np.concatenate(
        [
            w[..., None] * (xy[..., :1] * P[:, None, 2] - P[:, None, 0]),
            w[..., None] * (xy[..., 1:] * P[:, None, 2] - P[:, None, 1]),
        ],
        axis=0,
    )  # (2V, J, 4)
    X = np.linalg.svd(rows.transpose(1, 0, 2))[2][:, -1]  # (J, 4)
    with np.errstate(invalid="ignore", divide="ignore"):
        points = X[:, :3] / X[:, 3:]
    points[(w > 0).sum(axis=0) < 2] = np.nan
    return points


def triangulate_people(
    cameras: Sequence[Camera], views: Sequence[FrameDetections], config: TriangulationConfig | None = None
) -> Poses3D:
    """Poses (world mm) of the grouped 2D people in ``views`` (one per camera, image pixels). A pose's score is
    its mean used keypoint score times the share of views that see it; joints seen in fewer than two views
    take their parent joint's position (the pose stays complete, as the metrics need)."""
    cfg = config or TriangulationConfig()
    people = _people_2d(cameras, views, cfg)
    poses, scores = [], []
    for members in _cluster(people, cfg):
        group = [people[i] for i in members]
        cams = [cameras[p.view] for p in group]
        P = projections(cams)  # (K, 3, 4)
        xy = np.stack([p.normalized for p in group])  # (K, 15, 2)
        w = np.stack([p.score for p in group])  # (K, 15)
        limit = np.array([cfg.outlier_px * c.image_size[0] / 1920.0 / c.K[0, 0] for c in cams])[:, None]  # (K, 1)
        joints, used = _robust_dlt(P, xy, w, limit)
        # A view that reports an arm or a leg with left and right swapped (people seen from behind): swap it
        # back where the other side's 3D joints explain it better, then solve again.
        if _unswap(P, joints, xy, w):
            joints, used = _robust_dlt(P, xy, w, limit)
        w = np.where(used, w, 0.0)
        if np.isnan(joints).all():
            continue
        poses.append(_fill_missing(joints, [p.origin for p in group], np.stack([p.rays for p in group]), w))
        used = w > 0
        scores.append(float(w[used].mean() * len(group) / len(cameras)) if used.any() else 0.0)
    if not poses:
        return Poses3D.empty()
    return Poses3D(joints=np.stack(poses), scores=np.array(scores))


def _robust_dlt(P: np.ndarray, xy: np.ndarray, w: np.ndarray, limit: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Weighted DLT, dropping per joint the view of worst reprojection error (over ``limit`` (K, 1),
    normalised units) while three or more views remain. -> joints (J, 3), views used (K, J) bool."""
    w = w.copy()
    joints = _weighted_dlt(P, xy, w)
    j = np.arange(NUM_JOINTS)
    for _ in range(len(P) - 2):
        error = np.where(w > 0, _reprojection(P, joints, xy), -np.inf)  # (K, 15) normalised units
        worst = np.argmax(error / limit, axis=0)  # (15,)
        drop = (error[worst, j] > limit[worst, 0]) & ((w > 0).sum(axis=0) >= 3)
        if not drop.any():
            break
        w[worst[drop], j[drop]] = 0.0
        joints = _weighted_dlt(P, xy, w)
    return joints, w > 0


def _unswap(P: np.ndarray, joints: np.ndarray, xy: np.ndarray, w: np.ndarray) -> bool:
    """Swap, in place in ``xy`` and ``w``, the sides of a view's arm or leg whose keypoints reproject at
    most half as far from the other side's joints as from their own; True when anything was swapped."""
    error_own = _reprojection(P, joints, xy)  # (K, 15)
    error_flip = _reprojection(P, joints[list(FLIP)], xy)  # keypoint j against joint FLIP[j]
    changed = False
    for left, right in _SIDE_GROUPS:
        both = (w[:, left] > 0) & (w[:, right] > 0)  # (K, 3)
        own = np.where(both, error_own[:, left] + error_own[:, right], 0.0).sum(axis=1)
        flip = np.where(both, error_flip[:, left] + error_flip[:, right], 0.0).sum(axis=1)
        swap = np.isfinite(own) & both.any(axis=1) & (flip < 0.5 * own)
        for k in np.flatnonzero(swap):
            xy[k, left + right] = xy[k, right + left]
            w[k, left + right] = w[k, right + left]
            changed = True
    return changed


def _reprojection(P: np.ndarray, joints: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """(K, J) distance in normalised image units between ``joints`` (J, 3) projected by P and ``xy``; 0 for a
    NaN joint. Not ``triangulation.reprojection_error``, which is in units of the refinement's inlier gate and
    inf behind a camera: here plain normalised units, compared with ``outlier_px``."""
    X = np.concatenate([joints, np.ones((len(joints), 1))], axis=1)  # (J, 4)
    cam = np.einsum("kij,nj->kni", P, np.nan_to_num(X))  # (K, J, 3)
    with np.errstate(invalid="ignore", divide="ignore"):
        err = np.linalg.norm(cam[..., :2] / cam[..., 2:] - xy, axis=-1)
    return np.where(np.isnan(joints[:, 0])[None], 0.0, np.nan_to_num(err, nan=np.inf))


def _fill_missing(joints: np.ndarray, origins: list[np.ndarray], rays: np.ndarray, w: np.ndarray) -> np.ndarray:
    """NaN joints from a neighbour along the skeleton (repeated until none is left): the point of the joint's
    one ray nearest the neighbour where a single view saw it, else the neighbour's position. rays (K, J, 3)."""
    out = joints.copy()
    for _ in range(NUM_JOINTS):
        missing = np.isnan(out[:, 0])
        if not missing.any():
            break
        for a, b in BONES:
            for joint, other in ((b, a), (a, b)):
                if missing[joint] and not np.isnan(out[other, 0]):
                    out[joint] = out[other]
                    seen = np.flatnonzero(w[:, joint] > 0)
                    if len(seen) == 1:
                        o, d = origins[seen[0]], rays[seen[0], joint]
                        out[joint] = o + max(0.0, float((out[other] - o) @ d)) * d
                    missing[joint] = False
    return out

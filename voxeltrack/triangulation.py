"""Multi-view triangulation: points from their observations in several calibrated views, and the 3D joints
of the views' ungrouped candidates.

The refinement (refine.py) builds on these; they know nothing of poses. Points are world mm. Detections come
in pixels of each camera's full image and are solved in "normalised" coordinates: undistorted normalised
camera coordinates (``normalised``), where a camera is its projection [R | t] (3, 4) and x = (X_cam / Z_cam,
Y_cam / Z_cam). Whether an observation agrees with a point is decided in millimetres at the point or pixels
in the image, whichever is wider (``Inliers``), so that one setting means the same near and far.

- ``dlt``: weighted DLT of points from every view at once (many hypotheses per point in one batch);
  ``two_view``: the same from two views, vectorised over pairs of views;
- ``reprojection_error``: how far a point's projection lies from an observation, in units of the inlier gate;
- ``epipolar_distance``: how far a point of one view lies from the epipolar line of a point of another;
- ``candidate_joints``: the ungrouped candidates of every joint type triangulated into 3D joints, each
  candidate serving at most one of them, gated by the detector's noise as the frame shows it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from itertools import combinations

import cv2
import numpy as np

from .camera import Camera
from .io.detections import FrameDetections
from .skeleton import NUM_JOINTS, J

NEAR_MM = 100.0  # a point nearer the camera than this projects meaninglessly


def row_norm(x: np.ndarray) -> np.ndarray:
    """Euclidean length along the last axis of a float array: ``np.linalg.norm(x, axis=-1)``'s own arithmetic
    (the same bits), without its argument handling, which cost more than the arithmetic on the refinement's
    small arrays (tens of thousands of calls a session)."""
    return np.sqrt(np.add.reduce(x * x, axis=-1))


@dataclass(frozen=True)
class Inliers:
    """When an observation agrees with a 3D point: it reprojects within ``mm`` at the point's depth or within
    ``px`` in the image, whichever is wider (a far camera's pixel noise is centimetres)."""

    mm: float
    px: float

    def gate(self, focal: np.ndarray, z: np.ndarray) -> np.ndarray:
        """The gate in normalised image units at depth ``z`` mm for a camera of ``focal`` px."""
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.maximum(self.mm / z, self.px / focal)


def projections(cameras: Sequence[Camera]) -> np.ndarray:
    """The cameras' projections [R | t] (V, 3, 4) in normalised coordinates: world mm -> normalised x, y, 1
    up to the depth."""
    return np.stack([np.hstack([c.R, c.t[:, None]]) for c in cameras])


@dataclass(frozen=True)
class ViewArrays:
    """Per-view arrays the solvers reuse: the cameras, focal (V,) px (the mean of fx and fy) and their
    projections P (V, 3, 4) in normalised coordinates."""

    cameras: tuple[Camera, ...]
    focal: np.ndarray
    P: np.ndarray

    @classmethod
    def of(cls, cameras: Sequence[Camera]) -> ViewArrays:
        cams = tuple(cameras)
        focal = np.array([0.5 * (c.K[0, 0] + c.K[1, 1]) for c in cams])
        return cls(cams, focal, projections(cams))


def normalised(camera: Camera, pixels: np.ndarray) -> np.ndarray:
    """Undistorted normalised image coordinates (N, 2) of pixels (N, 2)."""
    if not len(pixels):
        return np.zeros((0, 2))
    pts = np.ascontiguousarray(pixels, np.float64).reshape(-1, 1, 2)
    return cv2.undistortPoints(pts, camera.K, camera.dist).reshape(-1, 2)


def two_view(Pa: np.ndarray, xa: np.ndarray, Pb: np.ndarray, xb: np.ndarray) -> np.ndarray:
    """DLT of n points from two views each: cameras Pa, Pb (n, 3, 4) or (3, 4) in normalised coordinates,
    points xa, xb (n, 2) -> (n, 3) world points.

    Solved inhomogeneously (the point's fourth coordinate 1): the 3x3 normal equations by their adjugate, in
    whole-array operations. The null vector of the 4x4 system by a batched eigh took about a third of a court
    frame's candidate joints (thousands of pairs); the two differ only for nearly parallel rays, whose points
    no inlier test accepts."""
    Pa, Pb = np.broadcast_to(Pa, (len(xa), 3, 4)), np.broadcast_to(Pb, (len(xb), 3, 4))
    A = np.stack(
        [
            xa[:, :1] * Pa[:, 2] - Pa[:, 0],
            xa[:, 1:] * Pa[:, 2] - Pa[:, 1],
            xb[:, :1] * Pb[:, 2] - Pb[:, 0],
            xb[:, 1:] * Pb[:, 2] - Pb[:, 1],
        ],
        axis=1,
    )  # (n, 4, 4)
    m = np.einsum("nri,nrj->nij", A[..., :3], A[..., :3])  # (n, 3, 3), symmetric
    b = -np.einsum("nri,nr->ni", A[..., :3], A[..., 3])  # (n, 3)
    m00, m01, m02, m11, m12, m22 = m[:, 0, 0], m[:, 0, 1], m[:, 0, 2], m[:, 1, 1], m[:, 1, 2], m[:, 2, 2]
    c00, c01, c02 = m11 * m22 - m12 * m12, m02 * m12 - m01 * m22, m01 * m12 - m02 * m11  # the adjugate's
    c11, c12, c22 = m00 * m22 - m02 * m02, m01 * m02 - m00 * m12, m00 * m11 - m01 * m01  # upper triangle
    det = m00 * c00 + m01 * c01 + m02 * c02
    with np.errstate(invalid="ignore", divide="ignore"):
        return (
            np.stack(
                [
                    c00 * b[:, 0] + c01 * b[:, 1] + c02 * b[:, 2],
                    c01 * b[:, 0] + c11 * b[:, 1] + c12 * b[:, 2],
                    c02 * b[:, 0] + c12 * b[:, 1] + c22 * b[:, 2],
                ],
                axis=1,
            )
            / det[:, None]
        )


def dlt(P: np.ndarray, xy: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Weighted DLT: cameras P (V, 3, 4) in normalised coordinates, points xy (V, N, 2), weights (V, H, N)
    -> (H, N, 3) world points, NaN where fewer than two views have weight."""
    V, Hn, N = w.shape
    rows = np.empty((Hn, N, 2 * V, 4))
    for v in range(V):
        wv = w[v][..., None]  # (H, N, 1)
        rows[:, :, 2 * v] = wv * (xy[v, :, 0, None] * P[v, 2] - P[v, 0])[None]
        rows[:, :, 2 * v + 1] = wv * (xy[v, :, 1, None] * P[v, 2] - P[v, 1])[None]
    # The null vector of A is the eigenvector of A^T A with the smallest eigenvalue: a 4x4 eigh per point is
    # several times cheaper than an SVD of the (2V, 4) rows.
    ata = np.einsum("hnri,hnrj->hnij", rows, rows)
    _, vecs = np.linalg.eigh(ata)
    X = vecs[..., 0]  # (H, N, 4)
    with np.errstate(invalid="ignore", divide="ignore"):
        pts = X[..., :3] / X[..., 3:]
    pts[(w > 0).sum(0) < 2] = np.nan
    return pts


def reprojection_error(rig: ViewArrays, points: np.ndarray, xy: np.ndarray, inliers: Inliers) -> np.ndarray:
    """Distance (V, H, N) between points (H, N, 3) and observations xy (V, N, 2) in normalised coordinates, in
    units of the inlier gate (``Inliers.gate``: under 1 agrees); inf for a point behind a camera or NaN."""
    # Three multiply-adds per camera coordinate: the einsum over (V, H, N) was five times slower on the solve's
    # arrays (its generic loop for a length-3 sum); the results differ from it by rounding only. (V, H, N, 3)
    R, X = rig.P[:, None, None, :, :3], points[None, :, :, None, :]  # (V, 1, 1, 3, 3), (1, H, N, 1, 3)
    cam = R[..., 0] * X[..., 0] + R[..., 1] * X[..., 1] + R[..., 2] * X[..., 2] + rig.P[:, None, None, :, 3]
    return _gated_error(cam, xy[:, None], rig.focal[:, None, None], inliers)


def _gated_error(cam: np.ndarray, xy: np.ndarray, focal: np.ndarray, inliers: Inliers) -> np.ndarray:
    """The offset of camera-frame points cam (..., 3) mm from observations xy (..., 2) normalised, in units of
    the inlier gate at each point's depth for its view's ``focal``; inf for a point behind the camera or NaN."""
    z = cam[..., 2]
    with np.errstate(invalid="ignore", divide="ignore"):
        err = row_norm(cam[..., :2] / z[..., None] - xy) / inliers.gate(focal, z)
    return np.where(z > NEAR_MM, err, np.inf)


def epipolar_distance(rig: ViewArrays, a: int, b: int, xa: np.ndarray, xb: np.ndarray) -> np.ndarray:
    """Distance (n,) in view b's normalised image units of points xb (n, 2) from the epipolar lines of the
    points xa (n, 2) of view a (both normalised coordinates)."""
    Ra, ta, Rb, tb = rig.P[a, :, :3], rig.P[a, :, 3], rig.P[b, :, :3], rig.P[b, :, 3]
    R = Rb @ Ra.T
    t = tb - R @ ta
    E = np.array([[0.0, -t[2], t[1]], [t[2], 0.0, -t[0]], [-t[1], t[0], 0.0]]) @ R
    lines = np.concatenate([xa, np.ones((len(xa), 1))], axis=1) @ E.T  # (n, 3) in view b
    num = np.abs(np.einsum("ni,ni->n", np.concatenate([xb, np.ones((len(xb), 1))], axis=1), lines))
    return num / np.maximum(np.linalg.norm(lines[:, :2], axis=1), 1e-12)


def usable(cand: np.ndarray, min_score: float) -> np.ndarray:
    """The candidates (N, 3) px, score scored at least ``min_score``; (0, 3) when there are none."""
    return cand[cand[:, 2] >= min_score] if len(cand) else np.zeros((0, 3))


def candidate_joints(
    rig: ViewArrays,
    views: Sequence[FrameDetections],
    inliers: Inliers,
    *,
    min_score: float,
    nms_mm: float,
    noise_sigmas: float = 0.0,
    min_gate_mm: float = 20.0,
) -> tuple[dict[int, tuple[np.ndarray, np.ndarray]], Inliers]:
    """The 3D joints (``joint_members``, ``refit``) of every joint type from the views' ungrouped candidates
    scored at least ``min_score``, with the two-view hypotheses of all joint types triangulated together, one
    batch per pair of views (a loop per joint type and pair cost more in numpy's per-call overhead than the
    arithmetic). Joint types without a hypothesis are left out.

    With ``noise_sigmas``, the candidates are gated at that many standard deviations of the detector's noise as
    the frame's necks and shoulders show it (``_spread_mm``; at least ``min_gate_mm``) wherever that is tighter
    than ``inliers.mm``: in a close group the wide gate let a crossing of two people's rays take three views'
    candidates, and the person's own two-view joint lost them. Returns the joints and the inlier test they were
    joined with."""
    V = len(views)
    cands = [[usable(det.candidates[j], min_score) for det in views] for j in range(NUM_JOINTS)]
    # Per view, all joint types' candidates at once: one undistortion call, and each pair of views' hypotheses
    # as the same-type entries of one cross table (a repeat and a tile per type and pair were most of the cost).
    label_v = [np.repeat(np.arange(NUM_JOINTS), [len(cands[j][v]) for j in range(NUM_JOINTS)]) for v in range(V)]
    xy_v = [
        normalised(rig.cameras[v], np.concatenate([cands[j][v][:, :2] for j in range(NUM_JOINTS)])) for v in range(V)
    ]
    score_v = [np.concatenate([cands[j][v][:, 2] for j in range(NUM_JOINTS)]) for v in range(V)]
    bounds = np.stack([np.searchsorted(label_v[v], np.arange(NUM_JOINTS + 1)) for v in range(V)])  # (V, J + 1)
    xy = [[xy_v[v][bounds[v][j] : bounds[v][j + 1]] for v in range(V)] for j in range(NUM_JOINTS)]
    # For ``joint_members``, every type's candidates in each view padded to one length (points at infinity are
    # never nearest, score 0), filled once per frame rather than per type and view.
    width = max(1, int(np.diff(bounds, axis=1).max()))
    xy_pad = np.full((NUM_JOINTS, V, width, 2), np.inf)
    score_pad = np.zeros((NUM_JOINTS, V, width))
    for v in range(V):
        at = np.arange(len(label_v[v])) - bounds[v][label_v[v]]  # each candidate's index within its type
        xy_pad[label_v[v], v, at] = xy_v[v]
        score_pad[label_v[v], v, at] = score_v[v]
    # Per pair of views, the same-type pairs of candidates near each other's epipolar line (the pair's own
    # essential matrix); then every pair's survivors triangulated and tested in one batch (a call per pair cost
    # more in numpy's per-call overhead than the arithmetic: ten pairs of five views, 28 of eight).
    blocks: list[tuple[int, int, np.ndarray, np.ndarray, np.ndarray]] = []  # (a, b, xa, xb, label)
    for a, b in combinations(range(V), 2):
        # Row-major over (candidate of a, candidate of b) of one type: the pairs type by type, each view a's
        # candidate with every one of view b's in turn.
        ia, ib = np.nonzero(label_v[a][:, None] == label_v[b][None])
        if not len(ia):
            continue
        xa, xb, label = xy_v[a][ia], xy_v[b][ib], label_v[a][ia]
        # Most pairs lie far from each other's epipolar line (a court of ten people). Loose on purpose (about
        # the gate of a point 1 m from the camera); the inlier test below decides.
        near = epipolar_distance(rig, a, b, xa, xb) < max(2 * inliers.px / rig.focal[b], 0.06)
        if near.any():
            blocks.append((a, b, xa[near], xb[near], label[near]))
    hyps: list[np.ndarray] = [np.zeros((0, 3))] * NUM_JOINTS  # per type (K, 3), pair by pair as above
    if blocks:
        va = np.concatenate([np.full(len(blk[2]), blk[0]) for blk in blocks])
        vb = np.concatenate([np.full(len(blk[2]), blk[1]) for blk in blocks])
        xa, xb, label = (np.concatenate([blk[i] for blk in blocks]) for i in (2, 3, 4))
        X = two_view(rig.P[va], xa, rig.P[vb], xb)
        # Only the pair's own views: the other V - 2 would be computed for nothing (28 pairs of 8 court views).
        meet = (_pair_error(rig, va, X, xa, inliers) < 1.0) & (_pair_error(rig, vb, X, xb, inliers) < 1.0)
        for j in np.unique(label[meet]):
            hyps[j] = X[meet & (label == j)]

    def solve(types: Sequence[int], gate: Inliers) -> dict[int, tuple[np.ndarray, np.ndarray]]:
        members = {
            j: joint_members(rig, xy_pad[j], score_pad[j], hyps[j], gate, nms_mm=nms_mm) for j in types if len(hyps[j])
        }
        return refit(rig, xy_v, score_v, bounds, members)

    found: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    if noise_sigmas:
        found = solve(_PROBE, inliers)
        sigma = _spread_mm(rig, xy, found)
        if sigma is not None and noise_sigmas * sigma < inliers.mm:
            inliers = Inliers(max(noise_sigmas * sigma, min_gate_mm), inliers.px)
            found = {}  # the probe's joints were solved with the wide gate
    rest = solve([j for j in range(NUM_JOINTS) if j not in found], inliers)
    return {j: found[j] if j in found else rest[j] for j in range(NUM_JOINTS) if len(hyps[j])}, inliers


def _pair_error(rig: ViewArrays, view: np.ndarray, X: np.ndarray, xy: np.ndarray, inliers: Inliers) -> np.ndarray:
    """``reprojection_error`` of points X (n, 3) each in its own view ``view`` (n,) against its observation there
    xy (n, 2) normalised: (n,) in units of the inlier gate, inf behind the camera."""
    P = rig.P[view]  # (n, 3, 4)
    cam = np.einsum("nij,nj->ni", P[:, :, :3], X) + P[:, :, 3]  # (n, 3)
    return _gated_error(cam, xy, rig.focal[view], inliers)


# The median of a 2D Gaussian offset's length is this many standard deviations (a Rayleigh distribution).
_RAYLEIGH_MEDIAN = float(np.sqrt(2.0 * np.log(2.0)))
# The joint types whose agreement gives the noise: seen by most views, rarely hidden, one per person.
_PROBE = (J["neck"], J["l_shoulder"], J["r_shoulder"])


def _spread_mm(
    rig: ViewArrays,
    xy: Sequence[Sequence[np.ndarray]],
    found: dict[int, tuple[np.ndarray, np.ndarray]],
    *,
    min_views: int = 3,
    min_offsets: int = 20,
) -> float | None:
    """The detector's noise, one standard deviation per image axis in mm at the point: the offsets of the
    candidates (``xy[j][v]`` normalised) from the 3D joints ``found`` (``refit``'s, per type) that at least
    ``min_views`` views agree on (two rays always meet, so a 2-view joint says nothing), each scaled up for the
    fit's own pull (m views fit 3 unknowns with 2m numbers), their median taken as a Rayleigh median. None with
    fewer than ``min_offsets`` offsets. Crossings of two people's rays count too, so it errs wide."""
    offsets = []
    for j, (points, members) in found.items():
        count = (members >= 0).sum(0)  # (M,)
        sel = count >= min_views
        inflate = np.sqrt(2.0 * count / np.maximum(2.0 * count - 3.0, 1.0))
        for v in range(len(xy[j])):
            rows = sel & (members[v] >= 0)
            if not rows.any():
                continue
            cam = points[rows] @ rig.P[v, :, :3].T + rig.P[v, :, 3]
            off = row_norm(cam[:, :2] / cam[:, 2:] - xy[j][v][members[v, rows]])
            offsets.append(off * cam[:, 2] * inflate[rows])
    if sum(len(o) for o in offsets) < min_offsets:
        return None
    return float(np.median(np.concatenate(offsets))) / _RAYLEIGH_MEDIAN


def joint_members(
    rig: ViewArrays,
    xy: np.ndarray,
    scores: np.ndarray,
    H: np.ndarray,
    inliers: Inliers,
    *,
    nms_mm: float,
) -> np.ndarray:
    """3D joints of one type from its ungrouped candidates (``xy`` (V, N, 2) normalised, each view's padded with
    points at infinity; ``scores`` (V, N)) and the hypotheses ``H`` (K, 3) where two of their rays meet: each takes
    the nearest candidate of every view that agrees; greedily by support, each candidate serves one 3D joint, and
    joints within ``nms_mm`` of a kept one are dropped. Returns the members (V, M) of each 3D joint: the
    candidate index of each view (-1: none); ``refit`` solves their points."""
    V = len(xy)  # all views at once
    cam = np.matmul(H[None], rig.P[:, :, :3].transpose(0, 2, 1)) + rig.P[:, None, :, 3]  # (V, K, 3)
    z = cam[..., 2]
    with np.errstate(invalid="ignore", divide="ignore"):
        diff = cam[:, :, None, :2] / z[..., None, None] - xy[:, None]  # (V, K, N, 2) normalised
        d = row_norm(diff) / np.maximum(inliers.mm / z, inliers.px / rig.focal[:, None])[..., None]
    d = np.where((z > NEAR_MM)[..., None], d, np.inf)
    near = d.argmin(-1)  # (V, K)
    nearest = np.take_along_axis(d, near[..., None], axis=-1)[..., 0]  # (V, K) in gate units
    hit = nearest < 1.0
    members = np.where(hit, near, -1)
    gain = np.where(hit, np.take_along_axis(scores, near, axis=1), 0.0)
    residual = np.where(hit, nearest, 0.0).sum(0)  # (K,) the hits' reprojection errors summed, in gate units
    # The pairs of one person's joint all find the same candidates: one hypothesis per set of candidates.
    base = int(members.max()) + 2
    if float(base) ** V < 2.0**62:  # one integer per column: np.unique along an axis is several times slower
        _, first = np.unique(((members + 1) * base ** np.arange(V)[:, None]).sum(0), return_index=True)
    else:
        _, first = np.unique(members, axis=1, return_index=True)
    members = members[:, first]
    H, gain, residual = H[first], gain[:, first], residual[first]
    # Most views first, then most weight; among equals (detectors that give every joint one score) the point
    # its candidates agree on best, not a crossing of two people's rays near one of them.
    order = np.lexsort((residual, -gain.sum(0), -(members >= 0).sum(0)))
    # The greedy pass in plain Python on lists: hundreds of hypotheses a frame, and numpy's per-call overhead on
    # a handful of numbers cost more than the arithmetic. A kept joint suppresses every hypothesis near it once.
    columns = members.T.tolist()  # (K, V)
    taken: list[set[int]] = [set() for _ in range(V)]
    suppressed = np.zeros(len(H), bool)
    kept_members: list[list[int]] = []
    for k in order.tolist():
        if suppressed[k]:  # checked first: a suppressed hypothesis needs no list of free candidates
            continue
        mine = [m if m >= 0 and m not in taken[v] else -1 for v, m in enumerate(columns[k])]
        if sum(m >= 0 for m in mine) < 2:
            continue
        for v, m in enumerate(mine):
            if m >= 0:
                taken[v].add(m)
        suppressed |= row_norm(H - H[k]) < nms_mm
        kept_members.append(mine)
    if not kept_members:
        return np.zeros((V, 0), int)
    return np.array(kept_members).T  # (V, M)


def refit(
    rig: ViewArrays,
    xy_v: Sequence[np.ndarray],
    score_v: Sequence[np.ndarray],
    bounds: np.ndarray,
    members: dict[int, np.ndarray],
) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """Joint type -> (points (M, 3) world mm, members (V, M)): the 3D joints of ``joint_members`` per type, each by
    weighted DLT on its candidates, all types in one batch (each point's solve is its own; one call per type was
    mostly numpy call overhead). The candidates per view, all types together: ``xy_v[v]`` (N_v, 2) normalised,
    ``score_v[v]`` (N_v,), type j's at rows ``bounds[v, j]`` to ``bounds[v, j + 1]``."""
    types = list(members)
    V = len(rig.cameras)
    sizes = [members[j].shape[1] for j in types]
    if not sum(sizes):
        return {j: (np.zeros((0, 3)), members[j]) for j in types}
    # Every type's members as rows of its view's candidates, then gathered view by view (a copy per type and
    # view was most of the cost).
    local = np.concatenate([members[j] for j in types], axis=1)  # (V, M) index within the type, -1: none
    row = local + np.repeat(bounds[:, types], sizes, axis=1)
    pts = np.zeros((V, sum(sizes), 2))
    w = np.zeros((V, 1, sum(sizes)))
    for v in range(V):
        sel = local[v] >= 0
        pts[v, sel] = xy_v[v][row[v, sel]]
        w[v, 0, sel] = score_v[v][row[v, sel]]
    points = dlt(rig.P, pts, w)[0]
    start = np.cumsum([0, *sizes])
    return {j: (points[lo:hi], members[j]) for j, lo, hi in zip(types, start[:-1], start[1:], strict=True)}


def masked_median(x: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Per row of ``x`` (M, K) the median of the entries ``mask`` keeps (NaN for a row it keeps none of)."""
    count = mask.sum(1)
    ordered = np.sort(np.where(mask, x, np.inf), axis=1)  # kept entries first
    lo, hi = np.maximum(count - 1, 0) // 2, count // 2
    rows = np.arange(len(x))
    with np.errstate(invalid="ignore"):
        return np.where(count > 0, 0.5 * (ordered[rows, lo] + ordered[rows, np.minimum(hi, x.shape[1] - 1)]), np.nan)

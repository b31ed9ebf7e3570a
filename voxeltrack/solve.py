"""Steps 4 and 5 of the refinement (``refine.py``): each joint's consensus triangulation from the observations the
refinement assigned to its pose, and the bone rules that keep the result a body.

Per joint, the joint as it stands and the two-view triangulation of every pair of observing views are hypotheses;
the one whose inliers weigh most wins (``SolveRules.views_first``: where 2D people observe the joint, the most
inlier views, their weight breaking ties), and the weighted DLT of its inliers, each view's rows scaled to its
reprojection error (``reprojection_dlt``), replaces the joint if it moved less than the rules allow. A joint one
vouched view sees moves onto that view's ray (``_onto_rays``). A joint no view sees stays as ARN put it unless that
breaks its bone to a joint the views place (``rehang_unseen``); a refined joint that breaks a bone is put back if
that mends it (``bone_prior``).

Distances in world mm; image points in each camera's undistorted, normalised coordinates (triangulation.py's
``normalised``); poses (P, J, 3) in paper joint order (skeleton.py).
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import combinations

import numpy as np

from .skeleton import BONE_ENDS, BONE_LIMITS_MM, FLIP, MIRROR_APART_MM, ROOT, J
from .triangulation import NEAR_MM, Inliers, ViewArrays, dlt, normalised, reprojection_error, row_norm, two_view

_BONE_LO, _BONE_HI = BONE_LIMITS_MM
_BONE_A, _BONE_B = BONE_ENDS


@dataclass(frozen=True)
class SolveRules:
    """The refinement's settings the solve takes (``refine.RefineConfig``, where each is explained)."""

    inliers: Inliers
    max_shift_mm: float
    person_max_shift_mm: float
    views_first: bool
    lone_ray: bool


def solve(
    rig: ViewArrays,
    initial: np.ndarray,
    obs: np.ndarray,
    weight: np.ndarray,
    vouched: np.ndarray,
    people: np.ndarray,
    cfg: SolveRules,
) -> tuple[np.ndarray, np.ndarray]:
    """Consensus triangulation of every joint (module doc, step 4) from ``initial`` (P, J, 3) -> joints
    (P, J, 3), views used (P, J). ``people`` (V, P, J): the observations 2D people gave (``views_first``)."""
    V, P, Jn = weight.shape
    N = P * Jn
    has = (weight > 0).reshape(V, N)
    # Undistorted, normalised image coordinates of every observation: (V, N, 2).
    xy = np.zeros((V, N, 2))
    flat = obs.reshape(V, N, 2)
    for v, cam in enumerate(rig.cameras):
        xy[v, has[v]] = normalised(cam, flat[v, has[v]])
    w = weight.reshape(V, N)
    X0 = initial.reshape(N, 3)
    pairs = list(combinations(range(V), 2))
    hyps = [X0]
    if pairs:
        a = np.array([p[0] for p in pairs])
        b = np.array([p[1] for p in pairs])
        # Two-view solutions only where both views observe the joint: (pairs, N, 3), NaN elsewhere.
        X2 = np.full((len(pairs), N, 3), np.nan)
        k, n = np.nonzero(has[a] & has[b])
        if len(k):
            X2[k, n] = two_view(rig.P[a[k]], xy[a[k], n], rig.P[b[k]], xy[b[k], n])
        hyps.extend(X2)
    H = np.stack(hyps)  # (1 + pairs, N, 3)
    err = reprojection_error(rig, H, xy, cfg.inliers)  # (V, 1 + pairs, N)
    inlier = (err < 1.0) & has[:, None]
    score = (inlier * w[:, None]).sum(0)  # (1 + pairs, N)
    limit = np.where(vouched.reshape(V, N).any(0), cfg.person_max_shift_mm, cfg.max_shift_mm)  # (N,)
    shift = row_norm(H - X0[None])  # (1 + pairs, N)
    score = np.where(np.isnan(H[..., 0]) | (shift > limit), -1.0, score)
    n_in = inlier.sum(0)
    rank = score + 1e-3 * n_in  # ties by weight go to the hypothesis with more inlier views
    if cfg.views_first:
        # Lexicographic: inlier views, then their weight (every weight is at most the largest score).
        by_views = np.where(score < 0, -1.0, n_in * (score.max(initial=0.0) + 1.0) + score)
        rank = np.where(people.reshape(V, N).any(0), by_views, rank)
    best = np.argmax(rank, axis=0)  # (N,); exact ties go to ARN's own joint (index 0)
    chosen = inlier[:, best, np.arange(N)]  # (V, N)
    enough = chosen.sum(0) >= 2
    X = reprojection_dlt(rig.P, xy, chosen * w)  # (N, 3)
    moved = row_norm(X - X0)
    good = enough & np.isfinite(moved) & (moved <= limit)
    out = np.where(good[:, None], X, X0)
    used = np.where(good, chosen.sum(0), 0)
    # A joint no two views agree on, but one view vouches for, lies on that view's ray (``_onto_rays``).
    lone = ~good & (vouched.reshape(V, N) & has).any(0)
    if cfg.lone_ray and lone.any():
        _onto_rays(rig, xy, np.where(vouched.reshape(V, N) & has, w, -1.0), X0, good, lone, limit, out, used, Jn)
    return out.reshape(P, Jn, 3), used.reshape(P, Jn)


# Reweighting passes of ``reprojection_dlt``: one comes within 5 mm of the least-squares reprojection solution on
# a near and far rig (tests/test_refine.py), more passes change it by under 0.1 mm.
_DEPTH_PASSES = 1


def reprojection_dlt(P: np.ndarray, xy: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Weighted DLT (cameras P (V, 3, 4) normalised, points xy (V, N, 2), weights w (V, N)) -> (N, 3), each view's
    rows divided by the point's depth in it, solved from the last solution: DLT's residual in a view is the
    reprojection error times that depth, so plain DLT weighs a camera 25 m away about 17 times as much as one at 6 m
    (squared), though the same pixel error there places the point four times worse."""
    X = dlt(P, xy, w[:, None])[0]
    for _ in range(_DEPTH_PASSES):
        depth = np.einsum("vk,nk->vn", P[:, 2, :3], X) + P[:, 2, 3, None]  # (V, N) mm, NaN where X is
        scale = np.where(np.isfinite(depth) & (depth > NEAR_MM), depth, np.nan)
        # A point behind a view that weighs it keeps the last solution.
        ok = (np.isfinite(scale) | (w == 0)).all(0)
        X = np.where(ok[:, None], dlt(P, xy, np.where(w > 0, w / np.where(ok, scale, 1.0), 0.0)[:, None])[0], X)
    return X


def _onto_rays(
    rig: ViewArrays,
    xy: np.ndarray,
    w: np.ndarray,
    X0: np.ndarray,
    good: np.ndarray,
    lone: np.ndarray,
    limit: np.ndarray,
    out: np.ndarray,
    used: np.ndarray,
    Jn: int,
) -> None:
    """Each ``lone`` joint of ``X0`` (N, 3) (N = poses x ``Jn``) onto the ray of its best view (weight ``w`` (V, N),
    -1: not vouched; normalised ``xy`` (V, N, 2)), if that moves it at most ``limit`` (N,). The ray fixes two of
    the three coordinates; the depth along it is a guess. Where the joint's parent in ``BONES`` is placed by the
    views (two of them agree on it, ``good``, or it is itself such a ray point) and the ray passes within reach
    of it, the depth is the one that gives the bone its mirror's length where the views place both of the
    mirror's ends, else its length in ``X0`` (within ``BONE_RANGE_MM`` either way), on the side of the parent
    that the bone points to, hung from the parent as placed, or on the side a child the views place allows
    (``_child_says``), or for an ankle where the views place the other shin, the side that shin points to
    (``_mirror_says``); elsewhere the point of the ray nearest the joint
    as it stands. ARN's own depth left limbs seen by one view 130-1070 mm off while that view's ray was within
    6 px of the truth (Panoptic-like default set, 150 frames). In place on ``out`` (N, 3) and ``used`` (N,)."""
    n = np.flatnonzero(lone)
    v = np.argmax(w[:, n], axis=0)  # the best view of each
    R, t = rig.P[v, :, :3], rig.P[v, :, 3]  # (L, 3, 3), (L, 3)
    centre = -np.einsum("lji,lj->li", R, t)  # camera centres, world
    ray = np.einsum("lji,lj->li", R, np.concatenate([xy[v, n], np.ones((len(n), 1))], 1))
    ray /= np.linalg.norm(ray, axis=1, keepdims=True)
    depth = np.einsum("li,li->l", X0[n] - centre, ray)  # of the joint as it stands
    placed = good.copy()
    joint = n % Jn
    chained = np.zeros(len(n), bool)  # depth from the bone to a placed parent
    # Parents first (``BONES`` lists every bone after its parent's); the mid-hip is derived from the hips later.
    for a, b, lo, hi in zip(_BONE_A, _BONE_B, _BONE_LO, _BONE_HI, strict=True):
        if ROOT in (a, b):
            continue
        sel = np.flatnonzero((joint == b) & placed[n - b + a])
        if not len(sel):
            continue
        k, parent = n[sel] - b + a, out[n[sel] - b + a]
        # The bone's length: its mirror's where the views place both of that bone's ends (a body's sides match;
        # ARN's length of a hidden bone is off by as much as the depth), else ARN's.
        ma, mb = n[sel] - b + FLIP[a], n[sel] - b + FLIP[b]
        length = np.where(
            good[ma] & good[mb],
            row_norm(out[ma] - out[mb]),
            row_norm(X0[n[sel]] - X0[k]),
        )
        length = np.clip(length, lo, hi)
        along = np.einsum("li,li->l", parent - centre[sel], ray[sel])  # the ray's point nearest the parent
        perp2 = np.sum((parent - centre[sel]) ** 2, -1) - along**2  # squared distance of the ray from the parent
        half = np.sqrt(np.maximum(length**2 - perp2, 0.0))
        # Of the two points at that length (one, where the ray passes farther), the one nearer the depth of
        # the bone as it stands hung from the placed parent: ARN's limb shapes are better than its positions.
        hung = np.einsum("li,li->l", parent + X0[n[sel]] - X0[k] - centre[sel], ray[sel])
        nearer = np.abs(along - half - hung) <= np.abs(along + half - hung)
        # ... unless a child the views place (a knee's ankle) finds its bone plausible from one of them alone.
        near_pt = centre[sel] + np.maximum(along - half, NEAR_MM)[:, None] * ray[sel]
        far_pt = centre[sel] + np.maximum(along + half, NEAR_MM)[:, None] * ray[sel]
        say = _child_says(near_pt, far_pt, n[sel] - b, b, out, good)
        say = np.where(
            say >= 0,
            say,
            _mirror_says(near_pt, far_pt, parent, out[mb] - out[ma], good[ma] & good[mb] & (b in _ANKLES)),
        )
        nearer = np.where(say >= 0, say == 0, nearer)
        at = np.where(nearer, along - half, along + half)
        point = centre[sel] + np.maximum(at, NEAR_MM)[:, None] * ray[sel]
        # A ray that passes farther from the parent than any such bone is long disagrees with it: no bone then.
        ok = (np.linalg.norm(point - X0[n[sel]], axis=1) <= limit[n[sel]]) & (perp2 <= hi**2)
        out[n[sel][ok]], used[n[sel][ok]] = point[ok], 1
        placed[n[sel][ok]] = chained[sel[ok]] = True
    rest = ~chained  # and the chained ones its bone would move too far
    on_ray = centre[rest] + np.maximum(depth[rest], NEAR_MM)[:, None] * ray[rest]
    near = np.linalg.norm(on_ray - X0[n[rest]], axis=1) <= limit[n[rest]]
    out[n[rest][near]], used[n[rest][near]] = on_ray[near], 1


def _child_says(
    near: np.ndarray, far: np.ndarray, base: np.ndarray, j: int, out: np.ndarray, good: np.ndarray
) -> np.ndarray:
    """(L,) which of two places of joint type ``j`` (``near``, ``far`` (L, 3) world mm) its children the views
    place (``good`` (N,), at ``out`` (N, 3), pose L's joints from index ``base`` (L,)) allow: 0 the near one, 1 the
    far one, -1 no say (no such child, or both or neither give its bone a plausible length). A bone seen end-on
    leaves two places a bone's length apart along the ray; ARN's limb, which picks one, can be a neighbour's
    (Panoptic-like default set, 150 frames: knees and elbows one view sees 470-800 mm off beside an ankle or a
    wrist the views place)."""
    say = np.full(len(base), -1)
    for a, c, lo, hi in zip(_BONE_A, _BONE_B, _BONE_LO, _BONE_HI, strict=True):
        if a != j or c == ROOT:
            continue
        child = base + c
        fits = [(lo <= d) & (d <= hi) for d in (row_norm(x - out[child]) for x in (near, far))]
        decided = good[child] & (fits[0] != fits[1]) & (say < 0)
        say[decided] = np.where(fits[0][decided], 0, 1)
    return say


# The joints whose place along a ray the other side's bone decides (``_mirror_says``): the ankles. Arms' sides
# differ more (one raised, one down): on the Panoptic-like default set (150 frames) AP50 97.0 with the arms too,
# 97.5 without; the knees too cost the Shelf close groups (20 frames, grouped) 0.5 mm of MPJPE (24.2 -> 24.7).
_ANKLES = (J["l_ankle"], J["r_ankle"])


def _mirror_says(
    near: np.ndarray, far: np.ndarray, parent: np.ndarray, mirror: np.ndarray, placed: np.ndarray
) -> np.ndarray:
    """(L,) which of two places (``near``, ``far`` (L, 3) world mm) of a joint hung from ``parent`` (L, 3) points
    its bone more the way its mirror bone (``mirror`` (L, 3), child minus parent) points, where the views place
    that bone (``placed`` (L,)): 0 the near one, 1 the far one, -1 no say. A shin seen end-on from a camera above
    leaves its ankle below the knee or above it; the other shin says which (ARN's, on a neighbour, often did not:
    Panoptic-like realistic set, 150 frames, ankles one view sees 400-700 mm off on the right ray)."""
    cos = [np.einsum("li,li->l", x - parent, mirror) / (row_norm(x - parent) + 1e-9) for x in (near, far)]
    return np.where(placed & (cos[0] != cos[1]), np.where(cos[0] > cos[1], 0, 1), -1)


def rehang_unseen(joints: np.ndarray, initial: np.ndarray, used: np.ndarray) -> np.ndarray:
    """Joints (P, J, 3) no view placed (``used`` (P, J) 0) whose bone to a joint the views placed is implausible,
    moved to mend it: a child hung from its placed parent by ARN's bone (``initial`` (P, J, 3), its length
    clipped into ``BONE_RANGE_MM``), a joint between placed ones to the nearest point that gives all its bones to
    them a plausible length. Parents first, so an unseen chain follows its moved root. ARN's hidden shin or
    forearm can sit 500-900 mm off on a neighbour's while its placed parent is the person's own, and then the
    bone prior (``bone_prior``) put the well-seen parent back to ARN's, next to it (Panoptic-like default set,
    150 frames: knees seen by 2-4 views left 330-560 mm off)."""
    out = joints.copy()
    placed = used > 0
    moved = np.zeros_like(placed)  # an unseen child of a moved joint follows it even where its bone held
    bones = [
        (a, b, lo, hi) for a, b, lo, hi in zip(_BONE_A, _BONE_B, _BONE_LO, _BONE_HI, strict=True) if ROOT not in (a, b)
    ]
    for a, b, lo, hi in bones:
        length = row_norm(out[:, a] - out[:, b])
        broken = (length < lo) | (length > hi)
        for p in np.flatnonzero((broken | moved[:, a]) & placed[:, a] & ~placed[:, b]):
            bone = initial[p, b] - initial[p, a]
            norm = np.linalg.norm(bone)
            if norm > 1e-6:
                out[p, b] = out[p, a] + bone * (np.clip(norm, lo, hi) / norm)
                placed[p, b] = moved[p, b] = True
        for p in np.flatnonzero(broken & ~placed[:, a] & placed[:, b]):
            mine = [(c if d == a else d, lo_, hi_) for c, d, lo_, hi_ in bones if a in (c, d)]
            ends = [(k, lo_, hi_) for k, lo_, hi_ in mine if placed[p, k]]
            point = _within_shells(out[p, a], [(out[p, k], lo_, hi_) for k, lo_, hi_ in ends])
            if point is not None:
                out[p, a] = point
                placed[p, a] = moved[p, a] = True
    return out


def _within_shells(x: np.ndarray, shells: list[tuple[np.ndarray, float, float]], steps: int = 20) -> np.ndarray | None:
    """A point near ``x`` (3,) within every shell (centre (3,), inner and outer radius, mm) by alternating
    projections onto them; None where none was reached."""
    for _ in range(steps):
        inside = True
        for centre, lo, hi in shells:
            d = x - centre
            r = np.linalg.norm(d)
            if lo <= r <= hi:
                continue
            inside = False
            x = centre + d * (np.clip(r, lo, hi) / max(r, 1e-6))
        if inside:
            return x
    return None


def bone_prior(joints: np.ndarray, initial: np.ndarray) -> np.ndarray:
    """Where a bone of a refined pose leaves the plausible range, put back ARN's joint at one of its ends if
    that makes every bone of that joint plausible (the end that moved more first); otherwise leave the pose.
    A refined joint next to a bad ARN joint is kept: the bad neighbour, not the refinement, breaks the bone; so is
    a shoulder whose ARN joint sits on the other shoulder (``MIRROR_APART_MM``): ARN had the arm left for right,
    and the bone breaks because the elbow sits on the other arm's, not because the views misplaced the shoulder."""
    out = joints.copy()
    length = row_norm(out[:, _BONE_A] - out[:, _BONE_B])  # (P, B)
    bad = (length < _BONE_LO) | (length > _BONE_HI)
    moved = row_norm(out - initial)  # (P, J)
    for p, b in zip(*np.nonzero(bad), strict=True):
        ends = (_BONE_A[b], _BONE_B[b])
        for j in sorted(ends, key=lambda k: -moved[p, k]):
            if moved[p, j] == 0.0:
                continue
            trial = out[p].copy()
            trial[j] = initial[p, j]
            if row_norm(trial[j] - trial[FLIP[j]]) < MIRROR_APART_MM[j]:
                continue
            mine = (j == _BONE_A) | (j == _BONE_B)
            lengths = row_norm(trial[_BONE_A[mine]] - trial[_BONE_B[mine]])
            if np.all((lengths >= _BONE_LO[mine]) & (lengths <= _BONE_HI[mine])):
                out[p] = trial
                moved[p, j] = 0.0
                break
    return out

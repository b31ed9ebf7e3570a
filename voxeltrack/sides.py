"""Left and right of each arm and leg: which of a 2D person's limbs a detector reported the other way round,
and which of a 3D pose's.

Detectors swap sides now and then (a person seen from behind, crossed legs, an arm across the body), and so
does ARN's cube (the legs left for right, sometimes with the hips). Each limb chain (shoulder-elbow-wrist,
hip-knee-ankle) can be read in four orders (``side_swaps``): as detected, the whole limb swapped, its distal
two alone (a forearm or a shin), or its root alone. The refinement (``refine.py``) decides the order three
ways, in this sequence:

1. ``consistent_sides``: across the views of one pose, by geometry alone. Two views' 2D people agree on a
   limb's labels when the rays of the same joint meet; the order of each view's limb is chosen so that the
   views agree with one another, and the labels most views reported as detected are kept. No 3D estimate is
   involved, so a pose ARN got mirrored cannot drag the detections with it.
2. ``side_votes``: the pose's own labels, where the (now consistent) views' 2D people fit it better in
   another order.
3. ``unswap``: a view's limb against the pose's projections, for the limbs step 1 could not decide (seen in
   one view only).

After the solve, ``facing_order`` and ``uncrossed_order`` relabel 3D poses whose body contradicts itself (a
twist past 90 degrees, a mirror against the nose, knees and ankles crossed below the hips).

Pixels are each camera's full image; rays and distances world mm (camera.py's conventions).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from .camera import project_views
from .skeleton import NUM_JOINTS, J
from .triangulation import NEAR_MM, ViewArrays, normalised, row_norm, usable

# Left/right chains a 2D detector swaps (an arm or a leg; a whole person seen from behind swaps both): (left,
# right) joints, proximal to distal. Where two limbs cross it may swap the forearms or the shins alone.
SIDES = tuple(
    (np.array([J["l_" + n] for n in names]), np.array([J["r_" + n] for n in names]))
    for names in (("shoulder", "elbow", "wrist"), ("hip", "knee", "ankle"))
)

# Rays further apart than this at their closest (mm) count as this far: a joint a view reported at another
# person's limb should cost a disagreement, not outweigh every other joint of the pair.
_RAY_CAP_MM = 200.0


def side_swaps(chain: int) -> tuple[np.ndarray, np.ndarray]:
    """The chain's joints (both sides, (6,)) and the orders that swap it (3, 6): the whole limb, its distal two
    (a forearm or a shin), its root alone (what is left of a whole limb swapped with its distal two put back).

    With the identity as order 0 these are orders 1, 2 and 3, and composing two orders is the XOR of their
    numbers (the whole limb is its root and its distal two swapped): ``consistent_sides`` relies on that."""
    left, right = SIDES[chain]
    both = np.concatenate([left, right])
    whole = np.concatenate([right, left])
    distal = np.concatenate([left[:1], right[1:], right[:1], left[1:]])
    proximal = np.concatenate([right[:1], left[1:], left[:1], right[1:]])
    return both, np.stack([whole, distal, proximal])


def _all_orders(chain: int) -> tuple[np.ndarray, np.ndarray]:
    both, swaps = side_swaps(chain)
    orders = np.vstack([both, swaps])
    both.flags.writeable = orders.flags.writeable = False  # shared by every caller
    return both, orders


# Built once: the refinement asks for them thousands of times a session, and building them was numpy call overhead.
_ORDERS = tuple(_all_orders(chain) for chain in range(len(SIDES)))


def _orders(chain: int) -> tuple[np.ndarray, np.ndarray]:
    """The chain's joints (6,) and all four orders (4, 6), the identity first (read-only)."""
    return _ORDERS[chain]


def limb_costs(
    persons: np.ndarray, projected: np.ndarray, ok: np.ndarray, min_score: float
) -> tuple[np.ndarray, np.ndarray]:
    """How far 2D people (K, J, 3) lie from poses' projections (K, J, 2), limb by limb (``SIDES``): the summed
    pixel distance (K, limbs, 4) of the limb's joints (both sides) in each of the four orders (as detected,
    then ``side_swaps``'), over the joints both seen and trusted (ok (K, J)); and how many those are (K, limbs)."""
    K = len(persons)
    costs = np.zeros((K, len(SIDES), 4))
    seen_count = np.zeros((K, len(SIDES)), int)
    for chain in range(len(SIDES)):
        both, orders = _orders(chain)
        seen = (persons[:, both, 2] >= min_score) & ok[:, both]  # (K, 6)
        d = row_norm(persons[:, orders, :2] - projected[:, None, both])  # (K, 4, 6)
        costs[:, chain] = np.where(seen[:, None], d, 0.0).sum(-1)
        seen_count[:, chain] = seen.sum(-1)
    return costs, seen_count


def reorder(persons: np.ndarray, codes: np.ndarray) -> np.ndarray:
    """2D people (K, J, 3) with each limb chain read in its order ``codes`` (K, limbs) (0: as they are)."""
    out = persons.copy()
    for chain in range(len(SIDES)):
        both, orders = _orders(chain)
        for k in np.flatnonzero(codes[:, chain]):
            out[k, both] = persons[k, orders[codes[k, chain]]]
    return out


def unswap(
    persons: np.ndarray, projected: np.ndarray, ok: np.ndarray, min_score: float, fixed: np.ndarray | None = None
) -> np.ndarray:
    """2D people (K, J, 3) with the left and right of each arm and leg (or of its forearm or shin, or its root
    alone) swapped back where the best-fitting swap lies within half the distance of the chain as detected
    from the poses' projections (K, J, 2) (ok (K, J): projections to trust, at least two joints). ``fixed``
    (K, limbs): limbs left as they are (their order was settled across views, ``consistent_sides``)."""
    costs, seen = limb_costs(persons, projected, ok, min_score)
    best = 1 + np.argmin(costs[..., 1:], axis=-1)  # (K, limbs)
    fits = (seen >= 2) & (np.take_along_axis(costs, best[..., None], -1)[..., 0] < 0.5 * costs[..., 0])
    if fixed is not None:
        fits &= ~fixed
    return reorder(persons, np.where(fits, best, 0))


def side_votes(
    persons: np.ndarray, projected: np.ndarray, ok: np.ndarray, pose: np.ndarray, num_poses: int, min_score: float
) -> np.ndarray:
    """(P, J) joint order of each pose: the identity, or an arm's or a leg's read in another of the four orders
    where at least two of the 2D people (K, J, 3) matched to the pose (``pose`` (K,) which) fit the pose's
    projections (K, J, 2) best in that order, within half the cost as detected, and more of them than fit it
    best as it is (ok (K, J) as ``unswap`` judges it).

    ARN's cube sometimes puts a person's legs left for right (5 of 449 poses on the Panoptic-like dev set,
    the hips with them) or crosses them (the shins alone), and a 2D person compared alone with such a pose
    would be 'put back' to agree with it in every view: a consistent, well supported, wrong pose."""
    costs, seen = limb_costs(persons, projected, ok, min_score)
    best = np.argmin(costs, axis=-1)  # (K, limbs)
    second = np.partition(costs, 1, axis=-1)[..., 1]
    clear = (seen >= 2) & (np.take_along_axis(costs, best[..., None], -1)[..., 0] < 0.5 * second)
    votes = np.zeros((num_poses, len(SIDES), 4), int)
    k, chain = np.nonzero(clear)
    np.add.at(votes, (pose[k], chain, best[k, chain]), 1)
    order = np.tile(np.arange(NUM_JOINTS), (num_poses, 1))
    winner = 1 + np.argmax(votes[..., 1:], axis=-1)  # (P, limbs)
    count = np.take_along_axis(votes, winner[..., None], -1)[..., 0]
    for p, chain in zip(*np.nonzero((count >= 2) & (count > votes[..., 0])), strict=True):
        both, orders = _orders(chain)
        order[p, both] = orders[winner[p, chain]]
    return order


def consistent_sides(
    rig: ViewArrays, persons: np.ndarray, view: np.ndarray, pose: np.ndarray, min_score: float
) -> tuple[np.ndarray, np.ndarray]:
    """Each limb of the 2D people (K, J, 3) matched to poses (``view``, ``pose`` (K,) which; one 2D person per
    view and pose) read so that the views of a pose agree (module doc, step 1) -> (2D people reordered
    (K, J, 3), which limbs were settled (K, limbs) bool).

    Between two views a limb read in relative order r costs the mean over the joints both see of the
    distance between their rays (capped at ``_RAY_CAP_MM``). Each view's order is chosen against the others'
    by coordinate descent from the orders as detected; the labels then kept are those most of the pose's
    views reported (a tie settles nothing). A view's order changes only where it halves that view's cost
    against the others; limbs fewer than two other views speak about are left unsettled."""
    K, V = len(persons), len(rig.cameras)
    settled = np.zeros((K, len(SIDES)), bool)
    if K < 2:
        return persons.copy(), settled
    poses, slot_pose = np.unique(pose, return_inverse=True)
    slot = np.full((len(poses), V), -1)  # (P', V): each pose's 2D person in each view
    slot[slot_pose, view] = np.arange(K)
    a, b = np.triu_indices(V, 1)
    pa, pb = slot[:, a], slot[:, b]  # (P', M)
    both = (pa >= 0) & (pb >= 0)
    origin, rays = _rays(rig, persons, view)  # (K, 3), (K, J, 3)
    seen = persons[:, :, 2] >= min_score  # (K, J)
    cost = np.zeros((len(poses), len(SIDES), V, V, 4))
    informed = np.zeros((len(poses), len(SIDES), V, V), bool)
    q, m = np.nonzero(both)
    for chain in range(len(SIDES)):
        mean, enough = _pair_costs(origin, rays, seen, pa[q, m], pb[q, m], chain)
        cost[q, chain, a[m], b[m]] = cost[q, chain, b[m], a[m]] = mean
        informed[q, chain, a[m], b[m]] = informed[q, chain, b[m], a[m]] = enough
    G = len(poses) * len(SIDES)
    present = np.repeat(slot >= 0, len(SIDES), axis=0)  # (G, V), G = pose-major, chain-minor
    code, improved, decided = _descend(cost.reshape(G, V, V, 4), informed.reshape(G, V, V), present)
    code, improved = code.reshape(len(poses), len(SIDES), V), improved.reshape(len(poses), len(SIDES), V)
    agree = decided.reshape(len(poses), len(SIDES), 1) & (improved | ((informed.sum(-1) >= 2) & (code == 0)))
    k = slot_pose, slice(None), view  # each 2D person's (pose, chain, view) entries
    return reorder(persons, code[k]), agree[k]


def _rays(rig: ViewArrays, persons: np.ndarray, view: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Camera centres (K, 3) and unit rays (K, J, 3), world, of the 2D people's joints."""
    K, Jn = persons.shape[:2]
    xy = np.zeros((K, Jn, 2))
    for v in np.unique(view):
        at = view == v
        xy[at] = normalised(rig.cameras[v], persons[at, :, :2].reshape(-1, 2)).reshape(-1, Jn, 2)
    R, t = rig.P[view, :, :3], rig.P[view, :, 3]  # (K, 3, 3), (K, 3)
    origin = -np.einsum("kji,kj->ki", R, t)
    rays = np.einsum("kji,kmj->kmi", R, np.concatenate([xy, np.ones((K, Jn, 1))], axis=-1))
    return origin, rays / np.linalg.norm(rays, axis=-1, keepdims=True)


def _pair_costs(
    origin: np.ndarray, rays: np.ndarray, seen: np.ndarray, a: np.ndarray, b: np.ndarray, chain: int
) -> tuple[np.ndarray, np.ndarray]:
    """(M, 4) cost of 2D people a and b (M,) each reading the chain in each relative order, and (M,) whether
    the pair shares at least two of its joints in every order (else its costs are 0: it says nothing)."""
    both, orders = _orders(chain)
    da = rays[a][:, None, both]  # (M, 1, 6, 3): a's joints as read
    db = rays[b][:, orders]  # (M, 4, 6, 3): b's in each order
    cross = np.cross(da, db)
    norm = row_norm(cross)
    common = seen[a][:, None, both] & seen[b][:, orders] & (norm > 1e-9)  # (M, 4, 6)
    w0 = (origin[a] - origin[b])[:, None, None, :]
    with np.errstate(divide="ignore", invalid="ignore"):
        gap = np.abs((w0 * cross).sum(-1)) / norm  # distance between the two lines
    gap = np.where(common, np.minimum(gap, _RAY_CAP_MM), 0.0)
    count = common.sum(-1)  # (M, 4)
    enough = (count >= 2).all(-1)
    return np.where(enough[:, None], gap.sum(-1) / np.maximum(count, 1), 0.0), enough


def _descend(
    cost: np.ndarray, informed: np.ndarray, present: np.ndarray, sweeps: int = 3
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For G groups of V views (a pose's limb; ``present`` (G, V) the views that saw it), orders (G, V)
    minimising the summed pair costs ``cost`` (G, V, V, 4) (the relative order of two views is the XOR of
    theirs; absent pairs cost 0), relabelled so that most present views keep their own (0); (G, V) whether
    each view's order beat its own by half; (G,) whether the labels were decided at all (False: as many
    views reported them one way as another)."""
    G, V = cost.shape[:2]
    code = np.zeros((G, V), int)

    def totals(cost: np.ndarray, code: np.ndarray, k: int | slice) -> np.ndarray:
        """(G, [V,] 4): view k's cost in each order, the others' as they stand."""
        rel = code[:, :, None] ^ np.arange(4)  # (G, V, 4): the relative order to each other view
        c = cost[:, k]
        return np.take_along_axis(c, rel if c.ndim == 3 else rel[:, None], axis=-1).sum(-2)

    # Most limbs' views agree as detected (no view would gain by another order): they need no descent.
    start = cost.sum(2)  # (G, V, 4): totals with every view as detected
    active = np.flatnonzero((start.min(-1) < start[..., 0]).any(-1))
    sub, sub_code = cost[active], code[active]
    rows = np.arange(len(active))
    for _ in range(sweeps):
        changed = False
        for k in range(V):
            t = totals(sub, sub_code, k)
            best = np.argmin(t, axis=1)
            better = t[rows, best] < t[rows, sub_code[:, k]]
            sub_code[better, k] = best[better]
            changed |= bool(better.any())
        if not changed:
            break
    code[active] = sub_code
    counts = np.stack([((code == c) & present).sum(1) for c in range(4)], axis=1)  # (G, 4)
    top = np.sort(counts, axis=1)
    decided = top[:, -1] > top[:, -2]
    code ^= np.argmax(counts, axis=1)[:, None]
    t = totals(cost, code, slice(None))  # (G, V, 4)
    mine = np.take_along_axis(t, code[..., None], axis=-1)[..., 0]
    improved = (code != 0) & (informed.sum(-1) >= 2) & (mine < 0.5 * t[..., 0]) & decided[:, None] & present
    return np.where(improved, code, 0), improved, decided


# A nose nearer the neck than this (mm, across the spine) says too little about which way the person faces.
_MIN_FACING_MM = 30.0
# A 2D person whose nose scores at least this share of its median joint score saw the face ("a front view"). A
# detector gives a hidden nose a fraction of a seen one's score, or none (the synthetic corruption: dropped 60%,
# else x0.1-0.6, while a seen joint's score stays within about 0.6-1.4 of its person's median). Relative, so
# that it holds for a detector that scores every joint low.
FRONT_NOSE_SHARE = 0.5


def front_against(
    rig: ViewArrays,
    joints: np.ndarray,
    people: Sequence[np.ndarray],
    owner: Sequence[np.ndarray],
    min_score: float,
    only: np.ndarray | None = None,
) -> np.ndarray:
    """(P, limbs) bool: whether a front view's 2D person reported the pose's (P, J, 3) world mm shoulders, or
    its hips, the other way round. ``people`` per view the 2D people (D, J, 3) as detected (before any
    relabelling), ``owner`` per view the pose each went to (-1: none); ``only`` (P,) bool, the poses to look at
    (the rest report nothing).

    A front view is a 2D person whose nose scores at least ``FRONT_NOSE_SHARE`` of its median joint score: it
    saw the face, where a detector labels left and right as they are; it swaps them on people seen from
    behind, where the nose is hidden. It reports a pair the other way round where the pair's two joints, read
    swapped, lie within half their distance as labelled from the pose's projections (px; a person seen
    side-on, the two joints one behind the other, reports nothing)."""
    P, V = len(joints), len(rig.cameras)
    against = np.zeros((P, len(SIDES)), bool)
    if P == 0:
        return against
    pixels, depth, in_fov = project_views(rig.cameras, joints.reshape(-1, 3))
    pixels = pixels.reshape(V, P, NUM_JOINTS, 2)
    ok = (in_fov & (depth > NEAR_MM)).reshape(V, P, NUM_JOINTS)
    look = np.ones(P, bool) if only is None else only
    for v, (persons, mine) in enumerate(zip(people, owner, strict=True)):
        for d in np.flatnonzero((mine >= 0) & look[np.maximum(mine, 0)]):
            p = mine[d]
            against[p] |= _front_reports_swapped(persons[d], pixels[v, p], ok[v, p], min_score)
    return against


def front_against_candidates(
    rig: ViewArrays,
    joints: np.ndarray,
    candidates: Sequence[Sequence[np.ndarray]],
    min_score: float,
    gate_mm: float,
    only: np.ndarray | None = None,
) -> np.ndarray:
    """``front_against`` for ungrouped candidates (per view, per joint type (C, 3) px and score): each pose's 2D
    person in a view is, per joint type, the candidate nearest its projection within ``gate_mm`` at its depth.
    The gate is wider than a shoulder's or a hip's width, so that a front view's candidates of a pose mirrored
    whole are found at the other side's projections."""
    P, V = len(joints), len(rig.cameras)
    against = np.zeros((P, len(SIDES)), bool)
    look = np.ones(P, bool) if only is None else only
    if not look.any():
        return against
    pixels, depth, in_fov = project_views(rig.cameras, joints.reshape(-1, 3))
    pixels = pixels.reshape(V, P, NUM_JOINTS, 2)
    depth = depth.reshape(V, P, NUM_JOINTS)
    ok = in_fov.reshape(V, P, NUM_JOINTS) & (depth > NEAR_MM)
    for v in range(V):
        scored = [usable(cand, min_score) for cand in candidates[v]]
        for p in np.flatnonzero(look & ok[v].any(1)):
            person = np.zeros((NUM_JOINTS, 3))
            for j, cand in enumerate(scored):
                if not len(cand) or not ok[v, p, j]:
                    continue
                gap = row_norm(cand[:, :2] - pixels[v, p, j])
                c = int(np.argmin(gap))
                if gap[c] <= gate_mm * rig.focal[v] / depth[v, p, j]:
                    person[j] = cand[c]
            against[p] |= _front_reports_swapped(person, pixels[v, p], ok[v, p], min_score)
    return against


def _front_reports_swapped(person: np.ndarray, there: np.ndarray, ok: np.ndarray, min_score: float) -> np.ndarray:
    """(limbs,) whether a 2D person (J, 3) px and score, if it saw the face, reports the shoulders or the hips the
    other way round from a pose's projections ``there`` (J, 2) px, ``ok`` (J,) in view (``front_against``)."""
    against = np.zeros(len(SIDES), bool)
    scored = person[:, 2] >= min_score
    if not scored[J["nose"]] or person[J["nose"], 2] < FRONT_NOSE_SHARE * np.median(person[scored, 2]):
        return against
    for chain, (left, right) in enumerate(SIDES):
        pair = np.array([left[0], right[0]])
        if (scored[pair] & ok[pair]).all():
            seen = person[pair, :2]
            kept = row_norm(seen - there[pair]).sum()
            swapped = row_norm(seen[::-1] - there[pair]).sum()
            against[chain] = swapped < 0.5 * kept
    return against


def facing_order(
    joints: np.ndarray,
    views: np.ndarray,
    against: np.ndarray | Callable[[np.ndarray], np.ndarray],
    *,
    pairs: bool = True,
) -> np.ndarray:
    """(P, J) joint order of each pose (P, J, 3) world mm: the identity, or the arms' or the legs' (hips
    included) left and right exchanged where the shoulders and the hips point more than 90 degrees apart
    about the spine and exactly one of the two contradicts the way the nose faces, or both exchanged where
    both contradict it, the two are not twisted apart, and a front view reported the shoulders or the hips
    the other way round (``against`` (P, limbs), ``front_against``; or a function of the poses (P,) bool it is
    asked about, which then only these need). Only where the nose, the shoulders and the
    hips each rest on at least two views (``views`` (P, J), as the solve used them): a joint ARN guessed can
    turn a pose as far, and relabelling would not mend it.

    Across the spine (neck minus the hips' midpoint) a person's right lies along forward x spine, forward the
    nose's offset from the neck: of 4974 synthetic bodies with the nose 30 mm or more off the neck (horizontal
    offsets), 2 had both pairs against it (the head turned back), none one pair alone, and shoulders and hips
    were never twisted more than 45 degrees apart. Consistent views (``consistent_sides``) still leave poses
    turned this way where most views' detector saw a limb pair, or the whole person, the other way round.

    A whole person comes out mirrored where most views saw them from behind, and then the views that saw the
    face were outvoted: without one of those the triangulated nose alone turned 57 such poses worse and 12
    better on the dev sets (100 frames; 26 and 2 of them the court's, whose cameras 15-25 m away place the nose
    hundreds of mm off).
    A twisted pose needs no front view: a detector swaps one limb pair in front and back views alike, and a
    twist past 90 degrees is wrong by itself."""
    P = len(joints)
    order = np.tile(np.arange(NUM_JOINTS), (P, 1))
    if P == 0:
        return order
    spine = _spine(joints)
    forward = _across(joints[:, J["nose"]] - joints[:, J["neck"]], spine)
    right = np.cross(forward, spine)
    lr = [_across(joints[:, right_[0]] - joints[:, left[0]], spine) for left, right_ in SIDES]  # shoulders, hips
    twisted = np.einsum("pi,pi->p", lr[0], lr[1]) < 0
    wrong = np.stack([np.einsum("pi,pi->p", v, right) < 0 for v in lr], axis=1)  # (P, limbs)
    placed = views[:, [J["nose"], *SIDES[0][0][:1], *SIDES[0][1][:1], *SIDES[1][0][:1], *SIDES[1][1][:1]]]
    facing = (row_norm(forward) >= _MIN_FACING_MM) & (placed >= 2).all(1)
    # Twisted: the one pair against the nose. Not twisted but both against it: the whole person, where a front
    # view says so (the docstring's last paragraph).
    pair = twisted & (wrong.sum(1) == 1) & pairs
    whole = ~twisted & (wrong.sum(1) == 2) & facing
    if callable(against):  # asked only about the poses it could turn, the rare ones
        against = against(whole) if whole.any() else np.zeros((P, len(SIDES)), bool)
    whole &= against.any(1)
    flip = wrong & (facing & (pair | whole))[:, None]
    for p, chain in zip(*np.nonzero(flip), strict=True):
        both, orders = _orders(chain)
        order[p, both] = orders[1]
    return order


def _spine(joints: np.ndarray) -> np.ndarray:
    """(P, 3) unit vectors from each pose's (P, J, 3) mid-hip (between the hips) up to its neck."""
    spine = joints[:, J["neck"]] - 0.5 * (joints[:, J["l_hip"]] + joints[:, J["r_hip"]])
    return spine / np.maximum(np.linalg.norm(spine, axis=-1, keepdims=True), 1e-9)


def _across(v: np.ndarray, spine: np.ndarray) -> np.ndarray:
    """(P, 3) vectors ``v`` less their part along the unit ``spine`` (P, 3) (``_spine``): across the body."""
    return v - np.einsum("pi,pi->p", v, spine)[:, None] * spine


def uncrossed_order(joints: np.ndarray, views: np.ndarray) -> np.ndarray:
    """(P, J) joint order of each pose (P, J, 3) world mm: the identity, or the legs' left and right exchanged
    below the hips, or the hips' alone, where both the knees and the ankles lie the other way round from the hips
    across the spine (their left-minus-right along the hips' left-minus-right below zero) and the views place
    all four (``views`` (P, J) at least 2, as the solve used them). The hips alone where they also disagree with
    the shoulders, else the knees and ankles (``side_swaps``' distal two). Legs do not cross like that: of the
    450 true poses of the Panoptic-like set (150 frames) none had its knees or its ankles closer than 168 mm to
    crossing, nor any of the Panoptic close groups' 58; the refined poses that had both crossed were wrong (the
    views' majority, seen from behind, gave them the legs left for right). A leg one view or none places was
    more often a neighbour's than swapped: relabelling those cost the Panoptic close groups 4 mm of MPJPE."""
    P = len(joints)
    order = np.tile(np.arange(NUM_JOINTS), (P, 1))
    if P == 0:
        return order
    spine = _spine(joints)
    hips = _across(joints[:, J["l_hip"]] - joints[:, J["r_hip"]], spine)
    legs = [J[f"{side}_{name}"] for side in "lr" for name in ("knee", "ankle")]
    crossed = (views[:, legs] >= 2).all(1)  # a leg one view or none places may be a neighbour's, not swapped
    for name in ("knee", "ankle"):
        crossed &= np.einsum("pi,pi->p", joints[:, J["l_" + name]] - joints[:, J["r_" + name]], hips) < 0
    # Which is wrong, the hips or the legs below them: the hips where they disagree with the shoulders.
    shoulders = joints[:, J["l_shoulder"]] - joints[:, J["r_shoulder"]]
    hips_wrong = np.einsum("pi,pi->p", _across(shoulders, spine), hips) < 0
    both, swaps = side_swaps(1)
    order[np.ix_(crossed & ~hips_wrong, both)] = swaps[1]  # the knees and ankles
    order[np.ix_(crossed & hips_wrong, both)] = swaps[2]  # the hips alone
    return order


# A pose's two knees, or its two ankles, are never this close: a joint is a body part's width across (of 20000
# sampled poses none had its knees or its ankles under 144 mm apart).
_LEGS_APART_MM = 100.0


def legs_apart(joints: np.ndarray, views: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Poses (P, J, 3) world mm and their ``views`` (P, J) with knees, then ankles, that sit within ``_LEGS_APART_MM``
    of each other taken apart: the one labelled for the other side of the spine from where the two sit (across the
    hips, as ``uncrossed_order`` measures it) hangs from its own parent by the other leg's bone, seen by no view.

    Views that swap a leg's labels make both labels' 3D joints at both of its joints, and where as many swap as do
    not, the refinement put the left and right knee (or ankle) on one of them, the other one's candidates left to
    nobody (Panoptic-like set, default corruption, ungrouped: a knee and an ankle 340 and 380 mm off, the other leg's
    within 20 mm). Hung by the other leg's bone, such a joint is a thigh's asymmetry off, not a leg's width."""
    joints, views = joints.copy(), views.copy()
    if not len(joints):
        return joints, views
    spine = _spine(joints)
    hips = _across(joints[:, J["l_hip"]] - joints[:, J["r_hip"]], spine)
    mid = 0.5 * (joints[:, J["l_hip"]] + joints[:, J["r_hip"]])
    for name, parent in (("knee", "hip"), ("ankle", "knee")):
        lr = [J["l_" + name], J["r_" + name]]
        close = np.linalg.norm(joints[:, lr[0]] - joints[:, lr[1]], axis=-1) < _LEGS_APART_MM
        left = np.einsum("pi,pi->p", 0.5 * (joints[:, lr[0]] + joints[:, lr[1]]) - mid, hips) > 0
        for p in np.flatnonzero(close):
            keep = 0 if left[p] else 1  # the side they sit on keeps its joint
            wrong, mate = lr[1 - keep], lr[keep]
            own, other = (J[s + "_" + parent] for s in ("lr"[1 - keep], "lr"[keep]))
            joints[p, wrong] = joints[p, own] + (joints[p, mate] - joints[p, other])
            views[p, wrong] = 0
    return joints, views

"""Step 2 of the refinement (``refine.py``) for ungrouped candidates: the views' candidates of each joint type
triangulated into 3D joints (``triangulation.candidate_joints``, once per frame) and assembled into the poses down
the kinematic tree (``_TREE``), each child a plausible bone length from its parent as placed; a limb joint near
no 3D joint may take the two-view point of candidates a crossing took from it (``_own_pair``); a joint no two
views place may take one view's candidate near where its bone puts it (``_lone_view``).

Distances in world mm; candidates in each camera's full image, pixels (camera.py's conventions); poses (P, J, 3)
in paper joint order (skeleton.py); observations (V, P, J, 2) px, NaN where none.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from itertools import combinations

import numpy as np
from scipy.optimize import linear_sum_assignment

from .camera import project_views
from .io.detections import FrameDetections
from .skeleton import BONE_RANGE_MM, FLIP, ROOT, J
from .triangulation import NEAR_MM, Inliers, ViewArrays, candidate_joints, normalised, row_norm, two_view, usable

_FORBIDDEN = 1e9  # cost of a pair outside the gate (scipy refuses infeasible inf matrices)

# The noise gate's floor (``TreeRules.noise_gate_sigmas``), mm at the point: a frame of near-perfect detections
# would otherwise gate out a calibration's own error.
_MIN_GATE_MM = 20.0

# Joint type -> 3D joints (M, 3) world mm and their candidates per view (V, M), -1: none. Key -1 marks "computed" and
# holds, as its one point, the inlier test the candidates were joined with (mm, px, 0: ``_joined_with``).
JointPoints = dict[int, tuple[np.ndarray, np.ndarray]]


@dataclass(frozen=True)
class TreeRules:
    """The refinement's settings the tree takes (``refine.RefineConfig``, where each is explained)."""

    inliers: Inliers
    min_score: float
    joint_nms_mm: float
    noise_gate_sigmas: float
    joint_gate_mm: float
    person_max_shift_mm: float
    lone_view_gate_mm: float


# Ungrouped candidates are assembled into each pose down the kinematic tree, parents first, so that a pose's
# joints stay one person's: a child joint must sit a plausible bone length from its parent's (already decided)
# position. The anchor (the neck, no parent) goes by distance to the pose's own joint; the hips hang from the
# neck and from each other, since in a close group ARN's hips sit between two people while its neck and shoulders
# are its own (Shelf-rig sequences of people 0.4-0.65 m apart, ungrouped: hips as anchors took a neighbour's).
# Yet the anchor must be a spine's length (``BONE_RANGE_MM``) from the pose's root, JEN's peak and so the person
# the pose stands for: where two poses' necks sit on one person (one pose straddling two people, its upper body
# on the neighbour), the second round gave the straddling one the other person's neck, however far (bench groups,
# ungrouped seed 1: a bent-over person's pose with the neighbour's upper body, its spine 1.3 m), and a ghost far
# off took a missed person's neck, the one that would have seeded them. Between two poses whose necks are near
# one point, the one whose root holds it at the shorter spine takes it (``_ANCHOR_SPINE_WEIGHT`` per mm of spine,
# against the distance to the pose's neck): the other is the one that straddles. The shoulders come before the
# hips, so that a hip must lie on its own shoulder's side (``_SIDE_OF``): from the neck alone a neighbour's hips
# are within reach, and a pose facing them took them (bench groups, ungrouped seed 1, frames 55-85: a pose with
# one person's upper body and the other's legs, another pose the swap).
_TREE: tuple[tuple[str, str | None], ...] = (
    ("neck", None),
    ("nose", "neck"),
    ("l_shoulder", "neck"),
    ("r_shoulder", "neck"),
    ("l_hip", "neck"),
    ("r_hip", "l_hip"),
    ("l_elbow", "l_shoulder"),
    ("r_elbow", "r_shoulder"),
    ("l_wrist", "l_elbow"),
    ("r_wrist", "r_elbow"),
    ("l_knee", "l_hip"),
    ("r_knee", "r_hip"),
    ("l_ankle", "l_knee"),
    ("r_ankle", "r_knee"),
)
# The tree's hip bones (the mid-hip is derived): neck to left hip, the torso's range widened by a hip; left to
# right hip, twice the mid-hip's range to a hip.
_TREE_RANGE_MM = {**BONE_RANGE_MM, ("neck", "l_hip"): (300.0, 850.0), ("l_hip", "r_hip"): (100.0, 440.0)}
# Small: ARN's neck decides, the spine only between near equals. Bench groups, ungrouped, per-joint MOTA of seeds
# 1 / 0: 80.0 / 82.6 without the spine; with its range alone 82.6 / 81.3; weight 0.1 83.9 / 81.9, 0.5 83.9 / 81.8,
# 1.0 82.8 / 81.8.
_ANCHOR_SPINE_WEIGHT = 0.1
# A shoulder that both sides' 3D joints claim (``_contested``) is taken only on its own side of the pose's hips' axis
# (ARN's hips: the tree places the shoulders first, see ``_TREE``): where a detector swaps a person's sides in as
# many views as it gets them right, both labels' 3D joints sit at both shoulders (``_without_mirrored`` keeps both),
# and ARN's cube, as unsure, had taken the swapped pair for a whole upper body, the arms following (Panoptic-like
# set, default corruption, ungrouped: MPJPE 22.8 -> 20.6 mm, with the hips placed first then; the same with ARN's).
# A torso twists less than a right angle. The same rule for elbows and wrists changed nothing there; for knees and
# ankles, which cross more often, it cost 1.4 mm.
_SIDE = {"l_shoulder": 1.0, "r_shoulder": -1.0}


# A limb's bone (upper arm, forearm, thigh, shin) is within this share of the same bone on the other side, where the
# tree placed both of that one's ends: a body is near enough symmetric, and two-view noise is tens of mm. Without
# it, a pose whose hidden ankle ARN had put on the neighbour's took it, a shin's range from its knee but 40% longer
# than its other shin, and the neighbour's pose, 130 mm off, was left a crossing (Panoptic-like set, default
# corruption, ungrouped: MPJPE 18.2 -> 17.7 mm, AP25 71.4 -> 73.8; Shelf close groups 41.4 -> 40.4; the Panoptic
# close groups 51.6 -> 52.2, a forearm turned away where the other one was wrong; 0.2 and 0.3 gave the same).
_SYMMETRY = 0.25

# Where two poses' joints sit on one 3D joint, the distance cannot say whose it is (their costs within ``_TIE_MM``):
# the first round's match then adds, for those poses, how far the bone from the placed parent is from the length
# the pose's own body implies, the other side's bone where the tree placed both its ends, else a share of its spine
# (mid-hip to neck as placed; adults' 50th percentile segments, as the synthetic bodies'). Bench groups, ungrouped
# seed 0 frame 108: two poses' knees on one person's knee (5 and 4 mm), the most pairs gave each the other's knee,
# 348 mm from the hip of a person whose spine implies 470. Bench groups, ungrouped, MOTA / IDF1 / per-joint switches:
# seed 0 89.9 / 93.9 / 54 -> 91.3 / 95.0 / 36, seed 1 93.9 / 96.5 / 24 -> 94.5 / 96.9 / 16; grouped identical; the
# same at 15 and 60 mm, and with the second round tied the same way too.
_TIE_MM = 30.0
_LIMB_PER_SPINE = {"elbow": 0.60, "wrist": 0.54, "knee": 0.86, "ankle": 0.84}


def _mirror_pairs(
    left: tuple[np.ndarray, np.ndarray], right: tuple[np.ndarray, np.ndarray], near_mm: float
) -> np.ndarray:
    """(Ml, Mr) which of a left type's 3D joints and the right type's (points, members as in ``JointPoints``) lie
    within ``near_mm`` of each other with no view among both's: a view reports one label at one place, so such
    a pair is the views disagreeing on a person's sides. Two people's joints at one place (hands touching) are
    seen together in the same views."""
    (pl, vl), (pr, vr) = left, right
    near = row_norm(pl[:, None] - pr[None]) < near_mm
    return near & ~((vl >= 0)[:, :, None] & (vr >= 0)[:, None, :]).any(0)


def _contested(points: JointPoints, j: int, near_mm: float) -> np.ndarray:
    """(M,) whether each 3D joint of type ``j`` has a mirror pair (``_mirror_pairs``) of the other side's type."""
    m = FLIP[j]
    if j not in points:
        return np.zeros(0, bool)
    if m not in points:
        return np.zeros(len(points[j][0]), bool)
    return np.asarray(_mirror_pairs(points[j], points[m], near_mm).any(1), bool)


# A hip is on its own shoulder's side: nearer that shoulder than the other (a torso turned less than a right angle;
# a neighbour's hip facing the pose is on its other side). Only where the shoulders straddle the neck, their middle
# within ``_SHOULDERS_AT_NECK_MM`` of it: else one of them is likely a neighbour's. Bench groups, ungrouped seeds
# 0 and 1, the tree's poses with neck and shoulders on their person: each own hip on its side by 49 mm or more, the
# shoulders' middle 21-58 mm from the neck (1st-99th percentile); with a shoulder off, 26-217 mm (median 146),
# and the test alone would turn away 202 of 422 own hips in reach, 70 with the straddle.
_SIDE_OF = {"l_hip": ("l_shoulder", "r_shoulder"), "r_hip": ("r_shoulder", "l_shoulder")}
_SHOULDERS_AT_NECK_MM = 100.0


def _on_its_side(placed: np.ndarray, found: np.ndarray, points: np.ndarray, name: str) -> np.ndarray:
    """(P, M) whether each 3D joint ``points`` (M, 3) is nearer each pose's shoulder of hip ``name``'s side than its
    other shoulder, where the tree placed the neck and both shoulders and they straddle it (elsewhere True)."""
    own, other = (J[s] for s in _SIDE_OF[name])
    middle = 0.5 * (placed[:, own] + placed[:, other])
    trusted = found[:, own] & found[:, other] & found[:, J["neck"]]
    trusted &= row_norm(middle - placed[:, J["neck"]]) <= _SHOULDERS_AT_NECK_MM
    nearer = row_norm(placed[:, own][:, None] - points[None]) <= row_norm(placed[:, other][:, None] - points[None])
    return nearer | ~trusted[:, None]


def assign_joint_points(
    rig: ViewArrays,
    views: Sequence[FrameDetections],
    obs: np.ndarray,
    weight: np.ndarray,
    grouped: np.ndarray,
    joints: np.ndarray,
    ok: np.ndarray,
    cfg: TreeRules,
    cache: JointPoints,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ungrouped candidates, joint type by joint type down ``_TREE``: triangulate them into 3D joints
        (``triangulation.candidate_joints``) and match them to the poses (Hungarian) by distance to the pose's joint
        (gated at ``joint_gate_mm``), allowing only those a plausible bone length from the pose's parent joint (the
        anchor's: a spine's length from the pose's root, the shorter spine breaking near ties; see ``_TREE``); the
        candidates behind a match fill that pose's observations in the views that have none yet. ``cache`` keeps
        the 3D joints of each type between passes. A joint whose parent was placed but that no 3D joint places may
    take one view's candidate (``_lone_view``). In place; returns (P, J) whether each pose joint got a 3D joint,
    (V, P, J) the lone views' observations, and (P, J) which of the joints placed are a pose's own pair
    (``_own_pair``): weaker evidence of a person than a 3D joint, so they do not vouch for the pose's support."""
    V, P, Jn = weight.shape
    placed = joints.copy()
    found = np.zeros((P, Jn), bool)
    lone = np.zeros((V, P, Jn), bool)
    paired = np.zeros((P, Jn), bool)
    # Per limb joint the lone view left to the other side's bone: parent, joint, candidates, those used, the poses
    # that may take one (before their parent's lone view), the bone's range.
    later: list[tuple[int, int, list[np.ndarray], list[np.ndarray], np.ndarray, tuple[float, float]]] = []
    held: dict[int, np.ndarray] = {}  # per joint type: its 3D joints a pose took, as its own type or the other side's
    for name, parent in _TREE:
        j = J[name]
        need = (grouped[:, :, j].sum(0) < 2) & (ok[:, :, j].sum(0) >= 2)  # (P,)
        if not need.any():
            continue
        cands = [usable(det.candidates[j], cfg.min_score) for det in views]
        # One view's candidates make no 3D joint, but may still give a joint one view sees (``_lone_view``).
        if not any(len(c) for c in cands):
            continue
        fill_joint_points(rig, views, cfg, cache)
        points, members = cache.get(j, (np.zeros((0, 3)), np.full((V, 0), -1)))
        own_count = len(points)
        source = _member_pixels(cands, members)  # (V, M, 3) the candidates behind each 3D joint, NaN: none
        mirrored = np.zeros(len(points), bool)  # the other side's 3D joints (``_relabelled_points``)
        mirror_at = np.zeros(0, np.int64)  # ... their indices among that type's 3D joints
        # A limb joint may take the other side's two-view 3D joint that a view's own label vouches for, where the
        # pose's other side as the tree placed it cannot reach it (below): two views with an arm left for right and
        # one with it right make only the swapped pair's 3D joints, each beyond an upper arm from the shoulder of
        # its label. Panoptic-like set, default corruption, ungrouped (ad hoc, 20 frames): AP25 79.3 -> 82.6, AP50
        # 86.4 -> 93.8, MPJPE 14.1 -> 11.5 mm; realistic 17.4 -> 16.0; Shelf close groups 40.5 -> 40.3; the Panoptic
        # close groups the same. Without the two-view and placed-side limits the realistic set lost an arm (a pose
        # whose own shoulder was 230 mm off took the other elbow's three-view joint).
        if parent is not None and name[2:] in _LIMB_PER_SPINE:
            flipped = _relabelled_points(rig, views, cands, members, cache, j, held.get(FLIP[j]), cfg.min_score)
            if flipped is not None:
                points = np.concatenate([points, flipped[0]])
                members = np.concatenate([members, flipped[1]], axis=1)
                source = np.concatenate([source, flipped[2]], axis=1)
                mirrored = np.concatenate([mirrored, np.ones(len(flipped[0]), bool)])
                mirror_at = flipped[3]
        # The other side's 3D joints only where the pose's own type left it nothing near (the second round).
        near = (row_norm(joints[:, j][:, None] - points[None]) <= cfg.joint_gate_mm) & ~mirrored[None]  # (P, M)
        expected = joints[:, j]
        unlike: np.ndarray | None = None  # (P, M) a limb bone's distance from the body's (``_TIE_MM``)
        prior = np.zeros(near.shape)  # (P, M) what the matching adds to the distance (mm)
        if parent is None:
            lo, hi = BONE_RANGE_MM[("neck", "mid_hip")]
            spine = row_norm(joints[:, ROOT][:, None] - points[None])  # (P, M)
            plausible = (spine >= lo) & (spine <= hi)
            prior = _ANCHOR_SPINE_WEIGHT * spine
        else:
            # A child is expected where the pose's own bone vector puts it from the parent as placed: ARN's
            # limb shapes are better than its absolute positions when a whole pose sits off its person.
            k = J[parent]
            expected = placed[:, k] + (joints[:, j] - joints[:, k])
            lo, hi = _TREE_RANGE_MM[(parent, name)]
            bone = row_norm(placed[:, k][:, None] - points[None])
            plausible = (bone >= lo) & (bone <= hi)
            if name in _SIDE:
                across = placed[:, J["l_hip"]] - placed[:, J["r_hip"]]  # (P, 3), ARN's hips
                side = np.einsum("pmk,pk->pm", points[None] - placed[:, k][:, None], across)  # from the neck
                plausible &= ~((_SIDE[name] * side <= 0) & _contested(cache, j, cfg.joint_nms_mm)[None])
            if name in _SIDE_OF:
                plausible &= _on_its_side(placed, found, points, name)
            # A limb's bone as long as the other side's, where the tree placed both of that one's ends (``_SYMMETRY``).
            mk, mj = FLIP[k], FLIP[j]
            if mj != j and mk not in (k, j):  # a limb: not the neck's bones, nor the hips' one
                other = row_norm(placed[:, mj] - placed[:, mk])  # (P,)
                both = found[:, mj] & found[:, mk]
                plausible &= ~both[:, None] | (np.abs(bone - other[:, None]) <= _SYMMETRY * other[:, None])
                hips = 0.5 * (placed[:, J["l_hip"]] + placed[:, J["r_hip"]])
                implied = np.where(both, other, _LIMB_PER_SPINE[name[2:]] * row_norm(placed[:, J["neck"]] - hips))
                unlike = np.abs(bone - implied[:, None])  # (P, M) mm
                if mirrored.any():
                    # The other side's joint only where the pose's own other side, placed by the tree, cannot reach it.
                    reach = row_norm(placed[:, mk][:, None] - points[None])
                    theirs = ~found[:, mk][:, None] | ((reach >= lo) & (reach <= hi))
                    plausible &= ~(mirrored[None] & theirs)
        cost = row_norm(expected[:, None] - points[None])  # (P, M) mm, what the gates judge
        # Two rounds: near the pose's own joint first; then the points nobody took go to the poses still
        # without one, wherever a plausible bone from the parent reaches (ARN put a hidden limb on a
        # neighbour's, whose joint the neighbour has just taken; its own is what is left).
        taken = np.zeros(len(points), bool)
        if j in held:
            taken[:own_count] = held[j]
        spoiled = np.zeros(len(points), bool)  # 3D joints that lost a candidate to ``_own_pair``
        for second, (allowed, gate) in enumerate(
            ((near, cfg.joint_gate_mm), (np.ones_like(near), cfg.person_max_shift_mm))
        ):
            if second and parent is not None and name not in _SIDE and name not in _SIDE_OF:
                # Before reaching further: the pose's own two views, where a crossing took one of their candidates
                # (``_own_pair``).
                wanted = need & ~found[:, j] & ~(near & ~taken[None]).any(1)
                # Nor where the other side's 3D joint a view vouches for is in reach (``_relabelled_points``).
                wanted &= ~(mirrored[None] & plausible & ~taken[None] & (cost <= gate)).any(1)
                if wanted.any():
                    own = _OwnPair(wanted, expected, (lo, hi), J[parent], j)
                    before = found[:, j].copy()
                    spoiled = _own_pair(rig, cands, members, taken, own, ok, obs, weight, placed, found, cache, cfg)
                    paired[:, j] = found[:, j] & ~before
            allowed = allowed & plausible & (need & ~found[:, j])[:, None] & ~(taken | spoiled)[None] & (cost <= gate)
            extra = prior
            if not second and unlike is not None:
                extra = prior + np.where(_tied(np.where(allowed, cost, np.inf))[:, None], unlike, 0.0)
            pairs = gated_match(np.where(allowed, cost + extra, np.inf), np.inf)
            if not pairs:
                continue
            # Each pose and each point in one pair at most, so the round's fills are written at once, view by view
            # (a loop per pair and view cost more in numpy's per-call overhead than the copies).
            ps, ms = np.array(pairs).T
            taken[ms] = True
            placed[ps, j] = points[ms]
            found[ps, j] = True
            fill = ~np.isnan(source[:, ms, 0]) & np.isnan(obs[:, ps, j, 0])  # (V, pairs)
            for v in np.flatnonzero(fill.any(1)):
                at = np.flatnonzero(fill[v])
                obs[v, ps[at], j] = source[v, ms[at], :2]
                weight[v, ps[at], j] = source[v, ms[at], 2]
            if mirrored[ms].any():
                m_idx = mirror_at[ms[mirrored[ms]] - own_count]
                held.setdefault(FLIP[j], np.zeros(len(cache[FLIP[j]][0]), bool))[m_idx] = True
        held[j] = held.get(j, np.zeros(own_count, bool)) | taken[:own_count]
        if parent is not None and cfg.lone_view_gate_mm > 0:
            # Not where a point nobody took lies near the joint as it stands: the views may still agree on it.
            open_near = (near & ~taken[None]).any(1)
            wanted = need & ~found[:, j] & ~open_near & (found[:, J[parent]] | lone[:, :, J[parent]].any(0))
            used = [members[v, taken][members[v, taken] >= 0] for v in range(V)]
            if wanted.any():
                _lone_view(
                    rig, cands, used, wanted, placed, expected, (lo, hi), J[parent], j, ok, obs, weight, lone, cfg
                )
            if FLIP[j] != j and FLIP[J[parent]] not in (J[parent], j):  # a limb: see below
                later.append((J[parent], j, cands, used, need & ~found[:, j] & ~open_near, (lo, hi)))
    # A limb joint one view sees where ARN's bone missed that view's ray: from the other side's bone as placed, once
    # the tree has placed both sides, parents first. ARN puts a hidden ankle on the other ankle or the neighbour's,
    # and its shin from the placed knee then points there. Ungrouped MPJPE: Panoptic-like set, default corruption
    # 17.7 -> 15.5 mm (AP25 73.8 -> 79.3), realistic 19.0 -> 17.6; Panoptic close groups 52.2 -> 49.2; Shelf close
    # groups 40.4 -> 40.0 (the side the tree places second alone, right after its own lone view: 17.1, 17.9, 49.8,
    # 40.4).
    for k, j, cands, used, base, bone_range in later:
        mk, mj = FLIP[k], FLIP[j]
        still = base & (found[:, k] | lone[:, :, k].any(0)) & ~lone[:, :, j].any(0) & found[:, mj] & found[:, mk]
        if still.any():
            other = placed[:, k] + (placed[:, mj] - placed[:, mk])
            _lone_view(rig, cands, used, still, placed, other, bone_range, k, j, ok, obs, weight, lone, cfg)
    return found, lone, paired


def _member_pixels(cands: Sequence[np.ndarray], members: np.ndarray) -> np.ndarray:
    """(V, M, 3) the candidate (px, score) behind each of M 3D joints in each view (``members`` (V, M)), NaN: none."""
    out = np.full((*members.shape, 3), np.nan)
    for v, cand in enumerate(cands):
        has = members[v] >= 0
        if has.any():
            out[v, has] = cand[members[v, has]]
    return out


def _relabelled_points(
    rig: ViewArrays,
    views: Sequence[FrameDetections],
    cands: Sequence[np.ndarray],
    members: np.ndarray,
    cache: JointPoints,
    j: int,
    held: np.ndarray | None,
    min_score: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
    """The other side's two-view 3D joints (type ``FLIP[j]``) that no pose holds (``held`` (M,)) where a view outside
    their members has a candidate of type ``j`` (``cands``; none of a 3D joint of three or more views, ``members``
    (V, M)) within the gate the frame's candidates were joined with: views that disagree on a person's sides, where
    the views with the label right are too few to make a 3D joint of their own, so ``_without_mirrored`` has no pair
    to judge. Returns their points (A, 3), members as type ``j``'s (V, A: the vouching view's candidate, -1
    elsewhere), the candidates behind each (V, A, 3) px and score, NaN: none, and their indices among the other
    type's 3D joints (A,); None where there are none."""
    m = FLIP[j]
    if m not in cache:
        return None
    points, their = cache[m]
    # A two-view joint only: a view's label does not turn a joint three or more views agree on.
    free = (their >= 0).sum(0) == 2
    if held is not None:
        free &= ~held
    if not free.any():
        return None
    at = np.flatnonzero(free)
    pixels, depth, in_fov = project_views(rig.cameras, points[at])  # (V, A, 2), (V, A), (V, A)
    gate = _joined_with(cache)
    # Per view the candidate of type j nearest each joint's projection, where within the gate (-1: none). A candidate
    # of a joint of three or more views is that joint's evidence, not a vouch; one of a two-view joint may be a
    # crossing's (``_own_pair``).
    vouch = np.full((len(cands), len(at)), -1)
    for v, cand in enumerate(cands):
        mine = np.ones(len(cand), bool)
        mine[members[v][(members[v] >= 0) & ((members >= 0).sum(0) > 2)]] = False
        look = (their[v, at] < 0) & in_fov[v] & (depth[v] > NEAR_MM)
        if not mine.any() or not look.any():
            continue
        miss = np.where(mine[None], row_norm(pixels[v][:, None] - cand[None, :, :2]), np.inf)  # (A, n) px
        best = np.argmin(miss, axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            within = miss[np.arange(len(at)), best] <= gate.gate(rig.focal[v : v + 1], depth[v]) * rig.focal[v]
        vouch[v] = np.where(look & within, best, -1)
    keep = (vouch >= 0).any(0)
    if not keep.any():
        return None
    at, vouch = at[keep], vouch[:, keep]
    other = [usable(det.candidates[m], min_score) for det in views]
    source = _member_pixels(other, their[:, at])
    mine_px = _member_pixels(cands, vouch)
    return points[at], vouch, np.where(np.isnan(mine_px), source, mine_px), at


@dataclass(frozen=True)
class _OwnPair:
    """What ``_own_pair`` looks for: joint ``j`` of the ``wanted`` poses (P,), near ``expected`` (P, 3) world mm, a
    bone length within ``bone_range`` (mm) from the parent joint ``k`` as placed."""

    wanted: np.ndarray
    expected: np.ndarray
    bone_range: tuple[float, float]
    k: int
    j: int


def _own_pair(
    rig: ViewArrays,
    cands: Sequence[np.ndarray],
    members: np.ndarray,
    taken: np.ndarray,
    own: _OwnPair,
    ok: np.ndarray,
    obs: np.ndarray,
    weight: np.ndarray,
    placed: np.ndarray,
    found: np.ndarray,
    cache: JointPoints,
    cfg: TreeRules,
) -> np.ndarray:
    """Joint ``own.j`` of the ``own.wanted`` poses (P,) that no 3D joint near the pose places, from two views'
    candidates held by no pose and of no ``taken`` 3D joint (M,), one of them a two-view 3D joint's that nobody
    took: their two-view point, where it meets within the gate the frame's candidates were joined with
    (``_joined_with``), lies within ``joint_gate_mm`` of ``own.expected`` and a plausible bone length from the
    parent as placed; nearest first, each candidate to one pose. In place (``placed``, ``found`` (P, J), ``obs``,
    ``weight``); returns (M,) the 3D joints that lost a candidate to it, which nobody may take after.

    A candidate whose ray meets two other views' makes one 3D joint only (``triangulation.joint_members``: by
    views, then score). Where occlusion leaves a person's joint to two views and a third view's candidate (a
    neighbour's, a false detection) crosses one of them, scored higher, the crossing took the shared candidate,
    the person's own pair was never made, and the tree's second round gave the pose the crossing, 450-800 mm off
    (Panoptic-like set, default corruption, ungrouped: MPJPE 20.6 -> 18.2 mm, AP25 65.3 -> 71.4). Two candidates
    of no 3D joint are left alone (their pair failed the noise gate), as is a candidate of a joint of more views
    (more evidence than the pair): Shelf close groups, ungrouped, 41.3 mm before, 41.4 so; 42.0 taking from joints
    of any views, 43.0 meeting by the wide inlier gate rather than the frame's. The torso's joints keep their own
    side rules (``_SIDE``, ``_SIDE_OF``), so only the head and limbs come here."""
    V, j, k = len(cands), own.j, own.k
    gate = _joined_with(cache)
    # A two-view 3D joint nobody took: a pair that won its candidates over the person's own on score alone.
    crossing = ~taken & ((members >= 0).sum(0) == 2)  # (M,)
    spoiled = np.zeros(members.shape[1], bool)
    if not crossing.any():
        return spoiled
    free: list[np.ndarray] = []
    in_crossing: list[np.ndarray] = []  # per view (n,): the candidate is a crossing's
    toward: list[np.ndarray] = []  # per view (free, P): the candidate's ray passes where it could meet pose p's joint
    for v, cand in enumerate(cands):
        mine = np.ones(len(cand), bool)
        used = members[v, taken]
        mine[used[used >= 0]] = False
        free.append(np.flatnonzero(mine & unheld(cand, obs[v, :, j])))
        of = members[v, crossing]
        in_crossing.append(np.zeros(len(cand), bool))
        in_crossing[v][of[of >= 0]] = True
        toward.append(_toward(rig, v, cands[v][free[v], :2], own.expected, own.wanted & ok[v, :, j], gate, cfg))
    pairs: list[np.ndarray] = []  # (n, 4) view a, candidate, view b, candidate
    points: list[np.ndarray] = []
    for a, b in combinations(range(V), 2):
        # Only two rays that may both meet one wanted pose's joint, and one of them a crossing's (two candidates of
        # no 3D joint failed its noise gate, and one of a joint of more views lost to one with more evidence than
        # the pair): tested before they are triangulated (on the court, eight views and ten people, all pairs
        # cost 0.5 s a frame, and those of a crossing a quarter of a second).
        ia, ib = np.nonzero(toward[a].astype(np.int32) @ toward[b].T.astype(np.int32))
        ca, cb = free[a][ia], free[b][ib]
        crossed = in_crossing[a][ca] | in_crossing[b][cb]
        ca, cb = ca[crossed], cb[crossed]
        if not len(ca):
            continue
        xa, xb = normalised(rig.cameras[a], cands[a][ca, :2]), normalised(rig.cameras[b], cands[b][cb, :2])
        X = two_view(rig.P[a], xa, rig.P[b], xb)
        meet = np.ones(len(ca), bool)
        for v, x in ((a, xa), (b, xb)):
            cam = X @ rig.P[v, :, :3].T + rig.P[v, :, 3]
            z = cam[:, 2]
            with np.errstate(invalid="ignore", divide="ignore"):
                meet &= (z > NEAR_MM) & (row_norm(cam[:, :2] / z[:, None] - x) < gate.gate(rig.focal[v], z))
        n = int(meet.sum())
        pairs.append(np.stack([np.full(n, a), ca[meet], np.full(n, b), cb[meet]], 1))
        points.append(X[meet])
    if not sum(len(x) for x in points):
        return spoiled
    H, X = np.concatenate(pairs), np.concatenate(points)  # (N, 4), (N, 3)
    cost = row_norm(own.expected[:, None] - X[None])  # (P, N)
    bone = row_norm(placed[:, k][:, None] - X[None])
    allowed = own.wanted[:, None] & ok[H[:, 0], :, j].T & ok[H[:, 2], :, j].T & (cost <= cfg.joint_gate_mm)
    allowed &= (bone >= own.bone_range[0]) & (bone <= own.bone_range[1])
    claimed: set[tuple[int, int]] = set()
    for p, h in zip(*np.unravel_index(np.argsort(np.where(allowed, cost, np.inf), axis=None), cost.shape), strict=True):
        if not allowed[p, h]:
            break
        a, ca, b, cb = H[h].tolist()
        if found[p, j] or (a, ca) in claimed or (b, cb) in claimed:
            continue
        claimed |= {(a, ca), (b, cb)}
        placed[p, j], found[p, j] = X[h], True
        for v, c in ((a, ca), (b, cb)):
            obs[v, p, j], weight[v, p, j] = cands[v][c, :2], cands[v][c, 2]
            spoiled |= members[v] == c
    return spoiled


def _toward(
    rig: ViewArrays, v: int, pixels: np.ndarray, expected: np.ndarray, wanted: np.ndarray, gate: Inliers, cfg: TreeRules
) -> np.ndarray:
    """(n, P) whether the ray of each of view ``v``'s candidates (n, 2) px passes where its two-view point could
    meet, within ``gate``, a point within ``joint_gate_mm`` of a ``wanted`` pose's (P,) ``expected`` joint (P, 3)
    world mm. A bound that never refuses a pair ``_own_pair`` would accept: the ray of such a point X lies within
    asin(gate / distance) of the ray to the expected joint, and the candidate's ray within the reprojection gate
    (normalised units, no smaller than the angle it subtends) of X's, at X's depth no less than the joint's less
    the gate."""
    out = np.zeros((len(pixels), len(wanted)), bool)
    if not len(pixels) or not wanted.any():
        return out
    e = expected[wanted] @ rig.P[v, :, :3].T + rig.P[v, :, 3]  # (w, 3) camera mm
    dist = row_norm(e)
    reach = cfg.joint_gate_mm
    with np.errstate(invalid="ignore", divide="ignore"):
        spread = np.arcsin(np.clip(reach / dist, 0.0, 1.0))
        slack = gate.gate(rig.focal[v : v + 1], np.maximum(e[:, 2] - reach, NEAR_MM))
    x = np.concatenate([normalised(rig.cameras[v], pixels), np.ones((len(pixels), 1))], 1)
    cos = (x @ e.T) / (row_norm(x)[:, None] * dist[None])
    angle = np.arccos(np.clip(cos, -1.0, 1.0))
    # Everywhere a joint within reach of the camera (or behind it) could be: no bound.
    free = (reach >= dist) | (e[:, 2] - reach <= NEAR_MM)
    out[:, wanted] = free[None] | (angle <= spread[None] + slack[None] + 1e-6)
    return out


def _lone_view(
    rig: ViewArrays,
    cands: Sequence[np.ndarray],
    used: Sequence[np.ndarray],
    wanted: np.ndarray,
    placed: np.ndarray,
    expected: np.ndarray,
    bone_range: tuple[float, float],
    k: int,
    j: int,
    ok: np.ndarray,
    obs: np.ndarray,
    weight: np.ndarray,
    lone: np.ndarray,
    cfg: TreeRules,
) -> None:
    """Joint ``j`` of the ``wanted`` poses (P,) whose parent ``k`` the tree placed but that no two views' candidates
    place: one view's candidate whose ray passes within ``lone_view_gate_mm`` of where the pose's own bone puts
    the joint from the parent as placed (``expected`` (P, 3)), a plausible bone length (``bone_range``) from it,
    each candidate to one pose (Hungarian on that distance), and only where the ray passes no other pose's joint
    of this type nearer. Candidates ``used`` by a placed 3D joint, or that a pose already holds, are left out. The
    joint goes onto the ray nearest ``expected`` in ``placed``, the view's
    candidate becomes its observation, and ``lone`` (V, P, J) vouches for it, so the solve keeps it on that ray
    (``solve._onto_rays``). In place.

    Without it, a joint that occlusion left to one view kept ARN's position: a lone candidate near ARN's
    projection counts only where a second view agrees, and ARN's limb was often on a neighbour's or on a false
    blob (Panoptic-like set, ungrouped: 21 of 45 joints over 50 mm had one view with the person's own candidate)."""
    rows: list[tuple[int, int]] = []  # (view, candidate) per column of the cost
    points: list[np.ndarray] = []  # (P, 3) per column: where the joint would go
    cost: list[np.ndarray] = []
    for v, cand in enumerate(cands):
        if not len(cand):
            continue
        free = unheld(cand, obs[v, :, j])
        free[used[v]] = False
        idx = np.flatnonzero(free)
        if not len(idx):
            continue
        R, t = rig.P[v, :, :3], rig.P[v, :, 3]
        centre = -R.T @ t
        rays = np.concatenate([normalised(rig.cameras[v], cand[idx, :2]), np.ones((len(idx), 1))], 1) @ R  # (C, 3)
        rays /= row_norm(rays)[:, None]
        # Each ray's point nearest each expected joint at a plausible bone length from the parent: (P, C).
        depth, reach = _along_ray_within(centre, rays, placed[:, k], (expected - centre) @ rays.T, bone_range)
        X = centre + np.maximum(depth, NEAR_MM)[..., None] * rays[None]  # (P, C, 3)
        gap = row_norm(X - expected[:, None])
        # A ray that passes nearer another pose's joint of this type (as placed so far) is as likely that
        # pose's: in a close group the one view's candidate can be the neighbour's.
        rel = placed[:, j] - centre  # (P, 3)
        off = np.sqrt(np.maximum(np.sum(rel**2, -1)[:, None] - (rel @ rays.T) ** 2, 0.0))  # (P, C) from each ray
        others = np.where(np.eye(len(rel), dtype=bool)[..., None], np.inf, off[None]).min(1)  # (P, C)
        allowed = (wanted & ok[v, :, j] & np.isnan(obs[v, :, j, 0]))[:, None] & reach & (gap < others)
        rows += [(v, int(c)) for c in idx]
        points += list(X.transpose(1, 0, 2))
        cost.append(np.where(allowed, gap, np.inf))
    if not rows:
        return
    for p, m in gated_match(np.concatenate(cost, axis=1), cfg.lone_view_gate_mm):
        view, c = rows[m]
        placed[p, j] = points[m][p]
        obs[view, p, j] = cands[view][c, :2]
        weight[view, p, j] = cands[view][c, 2]
        lone[view, p, j] = True


def _along_ray_within(
    centre: np.ndarray, rays: np.ndarray, parent: np.ndarray, want: np.ndarray, bone_range: tuple[float, float]
) -> tuple[np.ndarray, np.ndarray]:
    """Depths (P, C) along each unit ray ``rays`` (C, 3) from ``centre`` (3,) nearest ``want`` (P, C) among those at
    a distance within ``bone_range`` of ``parent`` (P, 3), and (P, C) whether the ray reaches that shell at all."""
    lo, hi = bone_range
    along = (parent - centre) @ rays.T  # (P, C) the depth nearest each parent
    perp2 = np.sum((parent - centre) ** 2, -1)[:, None] - along**2
    inner = np.sqrt(np.maximum(lo**2 - perp2, 0.0))
    outer = np.sqrt(np.maximum(hi**2 - perp2, 0.0))
    # Two intervals of depth, [along - outer, along - inner] and [along + inner, along + outer]: the nearer clamp.
    near = np.clip(want, along - outer, along - inner)
    far = np.clip(want, along + inner, along + outer)
    return np.where(np.abs(near - want) <= np.abs(far - want), near, far), perp2 <= hi**2


def fill_joint_points(
    rig: ViewArrays, views: Sequence[FrameDetections], cfg: TreeRules, cache: JointPoints
) -> JointPoints:
    """``cache`` with every joint type's ``triangulation.candidate_joints``, computed once per frame (they depend on the
    detections alone, not on the poses); key -1 marks it done, also when no type had any, its one point holding
    the inlier test they were joined with (mm, px, 0: ``_joined_with``). Returns ``cache``."""
    if -1 not in cache:
        found, gate = candidate_joints(
            rig,
            views,
            cfg.inliers,
            min_score=cfg.min_score,
            nms_mm=cfg.joint_nms_mm,
            noise_sigmas=cfg.noise_gate_sigmas,
            min_gate_mm=_MIN_GATE_MM,
        )
        cache.update(_without_mirrored(found, cfg.joint_nms_mm))
        cache[-1] = (np.array([[gate.mm, gate.px, 0.0]]), np.zeros((len(views), 0), int))
    return cache


def _joined_with(cache: JointPoints) -> Inliers:
    """The inlier test the frame's candidates were joined into 3D joints with (``fill_joint_points``)."""
    mm, px, _ = cache[-1][0][0]
    return Inliers(float(mm), float(px))


def _without_mirrored(points: JointPoints, near_mm: float) -> JointPoints:
    """``points`` less each left or right 3D joint of a mirror pair (``_mirror_pairs``) whose other side has more
    views: the fewer are the detector's swap. A detector that swaps a person's sides in two views of five (seen from
    behind) makes both labels' joints at both of the person's shoulders, and the tree took the two views' pair for a
    whole upper body, its arms following (Panoptic-like set, default corruption, ungrouped: arms 400-1000 mm off;
    MPJPE 24.6 -> 22.8 mm)."""
    kept = dict(points)
    for j, m in enumerate(FLIP):
        if m <= j or j not in points or m not in points:
            continue
        pair = _mirror_pairs(points[j], points[m], near_mm)  # (Mj, Mm)
        nj, nm = (points[j][1] >= 0).sum(0), (points[m][1] >= 0).sum(0)
        drop_j = (pair & (nm[None] > nj[:, None])).any(1)
        drop_m = (pair & (nj[:, None] > nm[None])).any(0)
        kept[j] = (points[j][0][~drop_j], points[j][1][:, ~drop_j])
        kept[m] = (points[m][0][~drop_m], points[m][1][:, ~drop_m])
    return kept


def unheld(cand: np.ndarray, observed: np.ndarray) -> np.ndarray:
    """(n,) which of a view's candidates (n, >= 2) px no pose holds there: ``observed`` (P, 2) the poses'
    observations of the joint in that view, NaN where a pose has none."""
    held = observed[~np.isnan(observed[:, 0])]
    if not len(held) or not len(cand):
        return np.ones(len(cand), bool)
    return np.min(np.abs(cand[:, None, :2] - held[None]).sum(-1), axis=1) > 1e-6


def _tied(cost: np.ndarray) -> np.ndarray:
    """(P,) which poses (rows of ``cost`` (P, M) mm, inf: not allowed) share a point with another pose at a cost
    within ``_TIE_MM`` of each other."""
    best = cost.min(0, initial=np.inf)  # (M,)
    close = np.isfinite(cost) & (cost <= best[None] + _TIE_MM)
    return np.asarray((close & (close.sum(0) >= 2)[None]).any(1), bool)


def gated_match(cost: np.ndarray, gate: float) -> list[tuple[int, int]]:
    """Hungarian matching of rows to columns of ``cost`` (NaN/inf: forbidden), pairs over ``gate`` dropped."""
    allowed = np.isfinite(cost) & (cost <= gate)
    if not allowed.any():
        return []
    rows, cols = linear_sum_assignment(np.where(allowed, cost, _FORBIDDEN))
    return [(int(r), int(c)) for r, c in zip(rows, cols, strict=True) if allowed[r, c]]

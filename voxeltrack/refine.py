"""Pose refinement from the frame's 2D detections: the 3D estimate decides whose detection is whose, the
detections give the precision.

ARN's joints are soft-argmaxes of heatmaps averaged over the views. Where a joint is hidden in some views, the
average there holds a neighbour's blob or nothing, and the estimate is pulled towards it; in close groups a
whole pose can straddle two people. On real rigs the median joint matched triangulation while the tails
(ankles, wrists, the nose), cross-person confusions and ghosts carried the error. The detections the heatmaps
were made from are still at hand, so per frame:

1. Duplicates among ARN's poses (median joint distance under ``duplicate_mm``) are dropped, lower score first.
2. Every pose is projected into every view and detections are assigned to poses with mutual exclusion
   (Hungarian, gated in millimetres at the person's depth). Grouped 2D people go as wholes, by the median
   distance of their joints to the pose's projections, so a neighbour's wrist can never be taken from a 2D
   person. Left and right are sides.py's: the views' 2D people are first made to agree with one another on
   each arm and leg by geometry alone; where most of them have a pose's limb the other way round, the pose is
   relabelled (ARN's cube sometimes puts the legs left for right or crosses them); a limb only one view saw
   is put back against the pose. After the solve, a pose whose shoulders and hips face apart has the limb
   pair that contradicts its nose relabelled, one mirrored whole against its nose is turned back (from ungrouped
   candidates only this, where a view that saw the face has it the other way), and one whose knees and ankles
   both cross below the hips has them exchanged; a knee or ankle left on the other leg's hangs from its own
   parent by that leg's bone (``sides.legs_apart``).
   Ungrouped candidates are triangulated per joint type into 3D joints and assembled into the poses down the
   kinematic tree (``tree.py``), each child a plausible bone length from its parent as placed, the neck a spine's
   length from the pose's root; a joint whose parent is placed but that no two views place takes one view's
   candidate whose ray passes near where the pose's bone puts it (``tree._lone_view``); the lone candidates left go
   to whoever still lacks that joint in a view.
3. An observation whose joint projects inside the box of a nearer pose is down-weighted (``hidden_weight``):
   the detector may have reported the occluder's joint there (the paper's occlusion reasoning, per joint). One
   that the 2D person of a pose nearer the camera repeats in the same view is dropped (``drop_repeated``).
4. Each joint is re-solved by a consensus triangulation (steps 4 and 5 are ``solve.py``'s): the joint as it
   stands and the two-view triangulation of every pair of observing views are hypotheses; the one whose inliers
   (within ``inlier_mm`` at the point or ``inlier_px`` in the image) weigh most wins (where 2D people observe the
   joint: the most inliers, their weight breaking ties; ``views_first``), and the weighted DLT of its inliers, each
   view's rows scaled to its reprojection error (``solve.reprojection_dlt``), replaces the joint if it moved less
   than ``max_shift_mm`` (``person_max_shift_mm`` where a 2D person or the tree vouches for it). A joint one
   vouched view sees moves onto that view's ray, as far along it as keeps its bone from a parent the views place
   (``solve._onto_rays``); a joint no view sees stays as ARN put it, unless that breaks its bone to a joint the
   views place: then it hangs from that joint by ARN's bone, or sits between two such (``solve.rehang_unseen``).
5. A refined joint that makes one of its bones implausibly long or short is put back if that mends the bone.
6. Poses without the support of a real person (``min_support_views``, ``min_tree_joints``) are dropped as
   ghosts, after each pass; duplicates are suppressed again on the refined joints at the end.

Steps 2-5 run ``iterations`` times, each assignment from the last refinement. Distances in world mm; pixels in
each camera's full image (camera.py's conventions). The triangulation itself (DLT, two-view solutions, the
candidates' 3D joints) is triangulation.py's; this module decides what is triangulated with what.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import partial

import numpy as np

from .camera import Camera, project_views
from .io.detections import FrameDetections
from .seeds import SeedRules, seeds
from .sides import (
    consistent_sides,
    facing_order,
    front_against,
    front_against_candidates,
    legs_apart,
    side_votes,
    uncrossed_order,
    unswap,
)
from .skeleton import BONE_ENDS, BONE_LIMITS_MM, NUM_JOINTS, ROOT, J
from .solve import SolveRules, bone_prior, rehang_unseen, solve
from .tree import JointPoints, TreeRules, assign_joint_points, fill_joint_points, gated_match, unheld
from .triangulation import (
    NEAR_MM,
    Inliers,
    ViewArrays,
    masked_median,
    row_norm,
)

_BONE_LO, _BONE_HI = BONE_LIMITS_MM
_BONE_A, _BONE_B = BONE_ENDS


@dataclass(frozen=True)
class RefineConfig:
    """Settings of the refinement. Distances in mm; pixel distances are taken in mm at the pose's depth
    (pixels x depth / focal length), so one setting means the same on every camera."""

    enabled: bool = True
    iterations: int = 2
    person_gate_mm: float = 300.0  # a 2D person is assigned to a pose if its joints' median distance is under
    person_min_joints: int = 3  # ... over at least this many joints both have
    candidate_gate_mm: float = 250.0  # an ungrouped candidate is assigned to a pose's joint within this
    joint_gate_mm: float = 300.0  # a 3D joint triangulated from candidates goes to a pose's joint within this
    joint_nms_mm: float = 120.0  # two such 3D joints of one type closer than this are one
    # A joint of the tree no two views place may take one view's candidate whose ray passes this close to where
    # the pose's own bone puts it from its parent (``tree._lone_view``); 0: off.
    lone_view_gate_mm: float = 150.0
    inlier_mm: float = 60.0  # an observation agrees with a 3D point if it reprojects within this at the point
    inlier_px: float = 8.0  # ... or within this in the image, whichever is wider
    # Ungrouped candidates are triangulated with a gate of this many standard deviations of the detector's
    # noise as the frame shows it, where that is tighter than ``inlier_mm`` (``triangulation.candidate_joints``).
    # 0: always ``inlier_mm``.
    noise_gate_sigmas: float = 3.0
    max_shift_mm: float = 400.0  # a joint solved from lone candidates moves at most this far per pass
    # ... and one that a grouped 2D person or the kinematic tree vouches for this far: in a close group ARN's
    # whole pose, or a hidden limb, can sit on the neighbour (median 12 mm, yet 400-900 mm on some poses).
    person_max_shift_mm: float = 1500.0
    lone_ray: bool = True  # a joint one vouched view sees moves onto that view's ray (``solve._onto_rays``)
    # Where 2D people observe a joint, the hypothesis with the most inlier views wins, their weight only breaks
    # ties. By weight alone, two views' confident detections of a neighbour's or the mirrored joint outvoted
    # three weak (occluded) ones of the person's own (``voxeltrack bench groups``, grouped seed 0, continuity
    # off: joints solved from two views and over 100 mm 325 -> 256, all over 100 mm 8.1% -> 7.3%).
    views_first: bool = True
    hidden_weight: float = 0.25  # weight of an observation behind a nearer pose's box
    occluder_margin_mm: float = 150.0  # ... a pose at least this much nearer the camera
    # A 2D person's joint that a nearer pose's 2D person has too (within ``inlier_px``) is the occluder's: a
    # grouping detector hands a hidden joint the one in front (grouped seed 0 of ``voxeltrack bench groups``,
    # continuity off: joints over 100 mm 7.3% -> 6.9%).
    drop_repeated: bool = True
    min_score: float = 0.05  # detections scored below this are ignored
    # A pose is a ghost unless this many views' 2D people give it at least ``min_support_joints`` joints, or
    # the tree places ``min_tree_joints`` of its joints from candidates (measured on close groups of the Shelf
    # rig, ungrouped candidates: ghosts got 0-3 such joints, real people mostly 8-14).
    min_support_views: int = 2
    min_support_joints: int = 4
    min_tree_joints: int = 4
    duplicate_mm: float = 150.0  # two poses whose median joint distance is under this are one person
    # Ungrouped: a pose mirrored whole against its nose is turned back where a view that saw the face has its
    # shoulders or hips the other way (``sides.front_against_candidates``): a detector swaps the sides of a person
    # seen from behind, and three such views of five outvoted the two that saw the face (Shelf close groups,
    # ungrouped, 20 frames: MPJPE 47.7 -> 41.2 mm, p90 134.9 -> 94.5). That view's candidates nearest the pose's
    # projections within this form its 2D person, so wider than a shoulder's width; 0: off.
    front_view_gate_mm: float = 500.0
    # People JEN gave no root, seeded from the detections (``seeds.py``) for ARN and a second refinement: seeds
    # this far from every kept pose's root (or straddled: ``seeds.seeds``), with a score (mean keypoint score x share of
    # views) of at least this.
    recover_missed: bool = True
    recover_gap_mm: float = 300.0
    recover_min_score: float = 0.3

    def __post_init__(self) -> None:
        if self.iterations < 1:
            raise ValueError(f"iterations must be >= 1, got {self.iterations}")
        if not 0.0 <= self.hidden_weight <= 1.0:
            raise ValueError(f"hidden_weight must be in [0, 1], got {self.hidden_weight}")

    @property
    def seed_rules(self) -> SeedRules:
        """The settings ``seeds.seeds`` takes."""
        return SeedRules(self.min_score, self.min_support_joints, self.recover_gap_mm, self.recover_min_score)

    @property
    def tree_rules(self) -> TreeRules:
        """The settings ``tree.assign_joint_points`` and ``tree.fill_joint_points`` take."""
        return TreeRules(
            self.inliers,
            self.min_score,
            self.joint_nms_mm,
            self.noise_gate_sigmas,
            self.joint_gate_mm,
            self.person_max_shift_mm,
            self.lone_view_gate_mm,
        )

    @property
    def solve_rules(self) -> SolveRules:
        """The settings ``solve.solve`` takes."""
        return SolveRules(self.inliers, self.max_shift_mm, self.person_max_shift_mm, self.views_first, self.lone_ray)

    @property
    def inliers(self) -> Inliers:
        """``inlier_mm`` and ``inlier_px`` as the triangulation's inlier test."""
        return Inliers(self.inlier_mm, self.inlier_px)


@dataclass(frozen=True)
class Refined:
    """What refinement made of P input poses: ``keep`` (P,) bool, the poses it kept (ghosts and duplicates
    dropped); for the kept ones, ``joints`` (P', J, 3) world mm and ``views`` (P', J) how many views the final
    solve of each joint used (0: the joint as ARN put it); ``seeds``, roots of people no kept pose covers."""

    keep: np.ndarray  # (P,) bool
    joints: np.ndarray  # (P', J, 3)
    views: np.ndarray  # (P', J) int
    seeds: np.ndarray  # (S, 3) world mm, roots for ARN of people the input poses missed (``seeds.py``)
    seed_scores: np.ndarray  # (S,)
    # (S, J, 3) world mm: each seed's triangulated 2D people, NaN for a seed from lone hips. Where ARN's pose at a
    # seed lands on a neighbour, the estimator starts the seed's refinement from this instead.
    seed_joints: np.ndarray = field(default_factory=lambda: np.zeros((0, NUM_JOINTS, 3)))
    # (S,) for a seed from a lone neck, the seed from its person's hip (-1: none): a bent-over body's neck is half
    # a metre ahead of its hips, so ARN's poses at the two are its upper half and its legs (``join_halves``).
    seed_halves: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    # Poses dropped as ghosts (no support, ``min_support_views`` / ``min_tree_joints``) that duplicate no kept
    # pose nor each other: ``weak`` (P,) bool, disjoint from ``keep``, and their joints (W, J, 3) as refined up to
    # the pass that dropped them. A tracker may let them continue a track (a faint person seen at the edge of
    # two views), never start one (``EstimatorConfig.keep_unsupported``).
    weak: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    weak_joints: np.ndarray = field(default_factory=lambda: np.zeros((0, NUM_JOINTS, 3)))
    # The 3D joints triangulated from the views' candidates, per joint type (``candidate_joints``): they depend on
    # the detections alone, so a second refinement of the same frame takes them instead of triangulating again.
    joint_points: JointPoints = field(default_factory=dict)


def refine(
    cameras: Sequence[Camera],
    joints: np.ndarray,
    scores: np.ndarray,
    views: Sequence[FrameDetections],
    config: RefineConfig = RefineConfig(),  # noqa: B008 (frozen, so sharing the default is safe)
    joint_points: JointPoints | None = None,
    up: np.ndarray | None = None,
) -> Refined:
    """Refine poses ``joints`` (P, J, 3) world mm with root ``scores`` (P,) from one frame's detections,
    one ``FrameDetections`` per camera (image pixels, paper joints). See the module doc for the steps.
    ``joint_points``: an earlier refinement's of the same views (``Refined.joint_points``); ``up`` (3,): the
    capture space's up axis in world coordinates (the space's z), which seeds from lone necks need."""
    if len(views) != len(cameras):
        raise ValueError(f"{len(views)} views of detections for {len(cameras)} cameras")
    P = joints.shape[0]
    rig = ViewArrays.of(cameras)
    cache: JointPoints = {} if joint_points is None else joint_points  # filled when first needed
    if P == 0:
        seeds, seed_scores, seed_joints, seed_halves = _seeds(rig, views, joints, None, config, cache, up)
        none = np.zeros(0, bool)
        return Refined(
            none,
            joints.copy(),
            np.zeros((0, NUM_JOINTS), int),
            seeds,
            seed_scores,
            seed_joints=seed_joints,
            seed_halves=seed_halves,
            joint_points=cache,
        )
    keep = _suppress_duplicates(joints, scores, np.ones(P, bool), config.duplicate_mm)
    initial = joints.astype(np.float64)
    current = initial.copy()
    used = np.zeros(current.shape[:2], int)
    unsupported = np.zeros(P, bool)
    people_given = any(len(det.people) for det in views)
    sides: dict[bytes, tuple[np.ndarray, np.ndarray]] = {}  # consistent_sides by the 2D people matched
    for _ in range(config.iterations):
        # Ghosts leave after each pass, so the next assignment no longer lets them hold real people's joints.
        idx = np.flatnonzero(keep)
        obs, weight, vouched, people, real, owner, order = _assign(rig, current[idx], views, config, cache, sides)
        # Where most views' 2D people say a pose has an arm or a leg left for right, the pose is relabelled
        # (``sides.side_votes``), ARN's joints with it: the bone prior's fallback must be the same side's.
        current[idx] = np.take_along_axis(current[idx], order[..., None], axis=1)
        initial[idx] = np.take_along_axis(initial[idx], order[..., None], axis=1)
        solved, solved_used = solve(rig, current[idx], obs, weight, vouched, people, config.solve_rules)
        solved = bone_prior(rehang_unseen(solved, initial[idx], solved_used), initial[idx])
        # A pose turned against itself (``sides.facing_order``) has one limb pair's labels, or all of them, the
        # wrong way round. A twisted one only where views gave whole 2D people: from ungrouped candidates a twisted
        # pose more often holds a neighbour's shoulder or hip, which relabelling does not mend (4 such poses of 4
        # on the room set were made worse); there only a pose mirrored whole, where a view that saw the face says so.
        against = None
        if people_given:
            against = partial(front_against, rig, solved, [det.people for det in views], owner, config.min_score)
        elif config.front_view_gate_mm > 0:
            candidates = [det.candidates for det in views]
            against = partial(
                front_against_candidates, rig, solved, candidates, config.min_score, config.front_view_gate_mm
            )
        if against is not None:
            solved, solved_used, initial[idx] = _relabelled(
                facing_order(solved, solved_used, against, pairs=people_given), solved, solved_used, initial[idx]
            )
        # Knees and ankles both across from their hips are the legs left for right (``sides.uncrossed_order``).
        solved, solved_used, initial[idx] = _relabelled(
            uncrossed_order(solved, solved_used), solved, solved_used, initial[idx]
        )
        # A knee or ankle on the other leg's, where the views tie on its sides (``sides.legs_apart``): from
        # ungrouped candidates only, whose swapped labels make both sides' 3D joints at one knee. Where views give
        # whole 2D people it moved a right knee away (bench groups, grouped seed 0: MOTA 97.6 -> 97.4, IDF1 98.8 ->
        # 98.7), and of the dev sets' grouped rows changed only Campus close groups' (92.5 -> 92.2 mm with it).
        if not people_given:
            solved, solved_used = legs_apart(solved, solved_used)
        solved[:, ROOT] = 0.5 * (solved[:, J["l_hip"]] + solved[:, J["r_hip"]])
        current[idx], used[idx] = solved, solved_used
        keep[idx[~real]] = False
        unsupported[idx[~real]] = True
    # A second duplicate pass on the refined joints: two ARN peaks on one person converge onto the same
    # detections. The higher score survives.
    keep = _suppress_duplicates(current, scores, keep, config.duplicate_mm)
    weak = unsupported_apart(current, scores, keep, unsupported, config.duplicate_mm)
    seeds, seed_scores, seed_joints, seed_halves = _seeds(rig, views, current[keep], owner, config, cache, up)
    return Refined(
        keep,
        current[keep],
        used[keep],
        seeds,
        seed_scores,
        seed_joints=seed_joints,
        seed_halves=seed_halves,
        weak=weak,
        weak_joints=current[weak],
        joint_points=cache,
    )


# The joints a bent-over person's neck seed's pose has right (ARN's cube there holds the upper body); the hips and
# legs come from the hip seed's pose.
_UPPER = np.isin(
    np.arange(NUM_JOINTS),
    [J[n] for n in ("neck", "nose", "l_shoulder", "l_elbow", "l_wrist", "r_shoulder", "r_elbow", "r_wrist")],
)


def join_halves(
    joints: np.ndarray, views: np.ndarray, upper: np.ndarray, lower: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Poses ``joints`` (P, J, 3) world mm with their ``views`` (P, J) where pose ``upper[k]`` is the upper body and
    ``lower[k]`` the hips and legs of one person (the poses at a lone neck's seed and at its hip's, ``Refined.
    seed_halves``): each pair becomes one pose, the upper body's joints (``_UPPER``) from the first, the rest from
    the second, where the first's. Returns the joints, views and (P,) which poses remain."""
    joints, views = joints.copy(), views.copy()
    remain = np.ones(len(joints), bool)
    for u, lo in zip(upper, lower, strict=True):
        joints[u] = np.where(_UPPER[:, None], joints[u], joints[lo])
        views[u] = np.where(_UPPER, views[u], views[lo])
        joints[u, ROOT] = 0.5 * (joints[u, J["l_hip"]] + joints[u, J["r_hip"]])
        remain[lo] = False
    return joints, views, remain


def _relabelled(
    order: np.ndarray, solved: np.ndarray, used: np.ndarray, initial: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The refined joints (P, J, 3), their views (P, J) and ARN's joints (P, J, 3) in joint ``order`` (P, J)
    (``sides``' relabellings): the bone prior's fallback must stay the same side's."""
    return (
        np.take_along_axis(solved, order[..., None], axis=1),
        np.take_along_axis(used, order, axis=1),
        np.take_along_axis(initial, order[..., None], axis=1),
    )


def unsupported_apart(
    joints: np.ndarray, rank: np.ndarray, kept: np.ndarray, unsupported: np.ndarray, limit_mm: float
) -> np.ndarray:
    """(P,) the ``unsupported`` poses of ``joints`` (P, J, 3) whose median joint distance to every ``kept`` pose and
    to every higher-ranked unsupported one left is at least ``limit_mm``."""
    ranked = np.where(kept, np.inf, rank)  # the kept poses outrank every unsupported one
    return _suppress_duplicates(joints, ranked, kept | unsupported, limit_mm) & unsupported


def _seeds(
    rig: ViewArrays,
    views: Sequence[FrameDetections],
    kept: np.ndarray,
    owner: list[np.ndarray] | None,
    cfg: RefineConfig,
    cache: JointPoints,
    up: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``seeds.seeds`` of people no kept pose (K, J, 3) covers, with the refinement's settings and its frame's
    candidate joints ``cache`` (filled when first needed); none when ``recover_missed`` is off."""
    if not cfg.recover_missed:
        return np.zeros((0, 3)), np.zeros(0), np.zeros((0, NUM_JOINTS, 3)), np.zeros(0, int)
    return seeds(
        rig, views, kept, owner, cfg.seed_rules, partial(fill_joint_points, rig, views, cfg.tree_rules, cache), up
    )


def _suppress_duplicates(joints: np.ndarray, rank: np.ndarray, alive: np.ndarray, limit_mm: float) -> np.ndarray:
    """``alive`` less every pose whose median joint distance to a higher-ranked live pose is under the limit."""
    alive = alive.copy()
    order = np.argsort(-rank, kind="stable")
    d = np.median(row_norm(joints[:, None] - joints[None]), axis=-1)  # (P, P)
    for i, p in enumerate(order):
        if not alive[p]:
            continue
        for q in order[i + 1 :]:
            if alive[q] and d[p, q] < limit_mm:
                alive[q] = False
    return alive


def _assign(
    rig: ViewArrays,
    joints: np.ndarray,
    views: Sequence[FrameDetections],
    cfg: RefineConfig,
    cache: JointPoints,
    sides: dict[bytes, tuple[np.ndarray, np.ndarray]],
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, list[np.ndarray], np.ndarray]:
    """Detections assigned to poses (P, J, 3) in every view: observations (V, P, J, 2) px (NaN: none),
    their weights (V, P, J), whether a grouped 2D person or the tree vouches for each (V, P, J), whether a 2D
    person gave it (V, P, J), each pose's support
    (P,) whether the pose has the support of a real person (see ``RefineConfig.min_support_views``), per
    view the pose each 2D person was given to (-1: none), and each pose's joint order (P, J) as the views'
    2D people relabelled it (``sides.side_votes``): the observations are for the poses so relabelled."""
    V, (P, Jn) = len(rig.cameras), joints.shape[:2]
    pixels, depth, in_fov = project_views(rig.cameras, joints.reshape(-1, 3))
    pixels = pixels.reshape(V, P, Jn, 2)
    depth = depth.reshape(V, P, Jn)
    ok = in_fov.reshape(V, P, Jn) & (depth > NEAR_MM)
    mm_per_px = np.where(ok, depth, np.nan) / rig.focal[:, None, None]  # (V, P, J)
    hidden = _behind_nearer(pixels, depth, ok, cfg.occluder_margin_mm)
    obs = np.full((V, P, Jn, 2), np.nan)
    weight = np.zeros((V, P, Jn))
    grouped = np.zeros((V, P, Jn), bool)
    owner = [np.full(len(det.people), -1) for det in views]  # per view: the pose each 2D person went to
    matches: list[list[tuple[int, int]]] = []
    valids: list[np.ndarray] = []  # per view (D, J): the 2D people's joints scored at least min_score
    costs: list[np.ndarray] = []  # per view (P, D): median mm from each pose's projections to each 2D person
    claimed = np.zeros((V, P, Jn), bool)  # the joints of the 2D person each pose got in each view
    for v, det in enumerate(views):
        people = det.people
        if not len(people):
            matches.append([])
            valids.append(np.zeros((0, Jn), bool))
            costs.append(np.zeros((P, 0)))
            continue
        kp = people[:, :, :2]  # (D, J, 2)
        valid = people[:, :, 2] >= cfg.min_score  # (D, J)
        dist = row_norm(pixels[v][:, None] - kp[None]) * mm_per_px[v][:, None]  # (P, D, J)
        both = valid[None] & ok[v][:, None]
        dist = np.where(both, dist, np.nan)
        enough = both.sum(-1) >= cfg.person_min_joints
        median = masked_median(dist.reshape(-1, dist.shape[-1]), both.reshape(-1, both.shape[-1]))
        cost = np.where(enough, median.reshape(enough.shape), np.inf)
        matches.append(gated_match(cost, cfg.person_gate_mm))
        valids.append(valid)
        costs.append(cost)
    # The pose's own sides first, by the views' vote; then each 2D person's swapped chains are put back
    # against the relabelled projections. All matched (view, pose, person) triples at once.
    triples = np.array([(v, p, d) for v, pairs in enumerate(matches) for p, d in pairs], int).reshape(-1, 3)
    tv, tp = triples[:, 0], triples[:, 1]  # (K,) each: view, pose
    persons = np.stack([views[v].people[d] for v, _, d in triples]) if len(triples) else np.zeros((0, Jn, 3))
    # The views' agreement depends only on which 2D people went to which pose: the next pass, which mostly
    # matches the same, reuses it (``sides``, one refinement's memo).
    key = triples.tobytes()
    if key not in sides:
        sides[key] = consistent_sides(rig, persons, tv, tp, cfg.min_score)
    persons, settled = sides[key]
    order = side_votes(persons, pixels[tv, tp], ok[tv, tp], tp, P, cfg.min_score)  # (P, J)
    relabel = order[None]  # (1, P, J): the pose's joint j takes what it had at order[p, j]
    pixels = np.take_along_axis(pixels, relabel[..., None], axis=2)
    depth = np.take_along_axis(depth, relabel, axis=2)
    ok = np.take_along_axis(ok, relabel, axis=2)
    mm_per_px = np.take_along_axis(mm_per_px, relabel, axis=2)
    hidden = np.take_along_axis(hidden, relabel, axis=2)
    joints = np.take_along_axis(joints, order[..., None], axis=1)
    persons = unswap(persons, pixels[tv, tp], ok[tv, tp], cfg.min_score, fixed=settled)
    for v, p, d in triples.tolist():
        owner[v][d] = p
    # Each (view, pose) holds one 2D person at most (one Hungarian per view), and nothing yet: all written at once.
    scored = persons[:, :, 2] >= cfg.min_score  # (K, J)
    take = scored & ok[tv, tp]
    obs[tv, tp] = np.where(take[..., None], persons[:, :, :2], np.nan)
    weight[tv, tp] = np.where(take, persons[:, :, 2], 0.0)
    grouped[tv, tp] = take
    claimed[tv, tp] = scored
    # A grouping detector's split person: the pieces the Hungarian left over fill the joints their pose lacks.
    for v, det in enumerate(views):
        if matches[v]:
            _join_pieces(
                det.people,
                valids[v],
                costs[v],
                pixels[v],
                mm_per_px[v],
                ok[v],
                claimed[v],
                owner[v],
                obs[v],
                weight[v],
                grouped[v],
                cfg,
            )
    if cfg.drop_repeated:
        repeated = _repeated_by_nearer(obs, depth, ok, cfg)
        # The 2D person is still the pose's: it counts for its support (``min_support_views``), not its joint.
        obs[repeated] = np.nan
        weight[repeated] = 0.0
    found, lone, paired = assign_joint_points(rig, views, obs, weight, grouped, joints, ok, cfg.tree_rules, cache)
    # Where the tree placed a 3D joint its candidates are the observations: a lone view's candidate near the
    # projection may be a neighbour's, and would only vote against them; nor where one view vouches for the joint
    # (``tree._lone_view``): others' candidates near ARN's projection outvoted it. Decided for every view and joint at
    # once (each one's matching below changes its own observations alone), so that only those with a pose
    # free to take a candidate are visited.
    free_at = ok & np.isnan(obs[..., 0]) & ~(found | np.any(lone, axis=0))[None]  # (V, P, J)
    for v, j in zip(*np.nonzero(free_at.any(1)), strict=True):
        cand = views[v].candidates[j]
        if not len(cand):
            continue
        cand = cand[cand[:, 2] >= cfg.min_score]
        free = free_at[v, :, j]  # (P,)
        cost = row_norm(pixels[v, :, j][:, None] - cand[None, :, :2]) * mm_per_px[v, :, j, None]
        cost = np.where(free[:, None], cost, np.inf)
        # With no candidate within the gate of a free pose, neither the test below nor a matching is needed:
        # they would give nothing (the test only removes candidates).
        if not (cost <= cfg.candidate_gate_mm).any():
            continue
        # ... nor one another pose already holds in this view.
        mine = unheld(cand, obs[v, :, j])
        cand, cost = cand[mine], cost[:, mine]
        for p, c in gated_match(cost, cfg.candidate_gate_mm):
            obs[v, p, j] = cand[c, :2]
            weight[v, p, j] = cand[c, 2]
    # Support: views whose 2D person gave the pose ``min_support_joints`` joints, and the joints the tree
    # placed from candidates. A lone candidate near a projection is no support: a ghost finds those too.
    views_support = (grouped.sum(-1) >= cfg.min_support_joints).sum(0)
    # A pose's own pairs (``tree._own_pair``) place a joint but are no support: two free candidates meet by chance
    # too, and counted they made ghosts (Campus close groups, ungrouped: 3.4 -> 6.9% of true poses; the court 1 -> 5).
    real = (views_support >= cfg.min_support_views) | ((found & ~paired).sum(-1) >= cfg.min_tree_joints)
    weight = np.where(hidden, weight * cfg.hidden_weight, weight)
    # Observations a 2D person or the tree vouches for may move a joint further (``person_max_shift_mm``).
    return obs, weight, grouped | found[None] | lone, grouped, real, owner, order


# A grouping detector splits a person in two where its part affinities break (OpenPose on a partly occluded
# person: the upper body as one 2D person, the legs as another), so the Hungarian leaves one piece unclaimed: its
# joints are lost to the pose and it can seed a duplicate. Pieces share at most this many joint types.
_PIECE_OVERLAP = 1


def _join_pieces(
    people: np.ndarray,
    valid: np.ndarray,
    cost: np.ndarray,
    pixels: np.ndarray,
    mm_per_px: np.ndarray,
    ok: np.ndarray,
    claimed: np.ndarray,
    owner: np.ndarray,
    obs: np.ndarray,
    weight: np.ndarray,
    grouped: np.ndarray,
    cfg: RefineConfig,
) -> None:
    """One view's 2D people (D, J, 3) the Hungarian left unclaimed, given as pieces to the poses that hold
    another: a piece goes to the pose nearest it (``cost`` (P, D), median mm, within ``person_gate_mm``) among
    those whose claimed joints (P, J) it (nearly) misses, and fills only joints the pose lacks, each within
    ``person_gate_mm`` of its projection (``pixels`` (P, J, 2) at ``mm_per_px`` (P, J)). The piece is then that
    pose's (``owner`` (D,)), so it seeds nothing. In place; ``obs`` (P, J, 2), ``weight``, ``grouped`` (P, J)
    are this view's."""
    held = owner >= 0
    left = np.flatnonzero(~held)
    if not len(left) or not held.any():
        return
    has = np.zeros(len(claimed), bool)
    has[owner[held]] = True
    for d in left[np.argsort(np.min(cost[:, left], axis=0), kind="stable")]:
        overlap = (claimed & valid[d][None]).sum(-1)  # (P,)
        eligible = has & (overlap <= _PIECE_OVERLAP) & np.isfinite(cost[:, d]) & (cost[:, d] <= cfg.person_gate_mm)
        if not eligible.any():
            continue
        p = int(np.argmin(np.where(eligible, cost[:, d], np.inf)))
        person = unswap(people[d][None], pixels[p][None], ok[p][None], cfg.min_score)[0]
        near = row_norm(person[:, :2] - pixels[p]) * mm_per_px[p] <= cfg.person_gate_mm  # NaN: False
        take = (person[:, 2] >= cfg.min_score) & ok[p] & ~claimed[p] & near
        if not take.any():
            continue
        owner[d] = p
        claimed[p] |= valid[d]
        obs[p, take] = person[take, :2]
        weight[p, take] = person[take, 2]
        grouped[p, take] = True


def _repeated_by_nearer(obs: np.ndarray, depth: np.ndarray, ok: np.ndarray, cfg: RefineConfig) -> np.ndarray:
    """(V, P, J) observations (V, P, J, 2) px that another pose's observation of the same joint in the same view
    repeats (within ``inlier_px``) where that pose is nearer the camera by ``occluder_margin_mm`` (mean depth
    (V, P, J) of the joints ``ok`` sees): a grouping detector hands a hidden joint the occluder's."""
    body = _body_depth(depth, ok)  # (V, P)
    with np.errstate(invalid="ignore"):
        same = row_norm(obs[:, :, None] - obs[:, None]) < cfg.inlier_px  # (V, P, Q, J), NaN: False
    nearer = body[:, None, :] + cfg.occluder_margin_mm < body[:, :, None]  # (V, P, Q): Q nearer than P
    return np.any(same & nearer[..., None], axis=2)


def _body_depth(depth: np.ndarray, ok: np.ndarray) -> np.ndarray:
    """(V, P) each pose's mean depth (mm) in each view over its joints ``ok`` sees, inf where it sees none."""
    count = ok.sum(-1)
    return np.where(count > 0, np.where(ok, depth, 0.0).sum(-1) / np.maximum(count, 1), np.inf)


def _behind_nearer(pixels: np.ndarray, depth: np.ndarray, ok: np.ndarray, margin_mm: float) -> np.ndarray:
    """(V, P, J) whether each pose joint projects inside the joint box of another pose nearer the camera."""
    u, v = pixels[..., 0], pixels[..., 1]
    inf = np.inf
    lo_u, hi_u = np.where(ok, u, inf).min(-1), np.where(ok, u, -inf).max(-1)  # (V, Q)
    lo_v, hi_v = np.where(ok, v, inf).min(-1), np.where(ok, v, -inf).max(-1)
    body = _body_depth(depth, ok)  # (V, Q)
    inside = (u[..., None] >= lo_u[:, None, None]) & (u[..., None] <= hi_u[:, None, None])
    inside &= (v[..., None] >= lo_v[:, None, None]) & (v[..., None] <= hi_v[:, None, None])  # (V, P, J, Q)
    nearer = body[:, None, None, :] + margin_mm < depth[..., None]
    Pn = pixels.shape[1]
    other = ~np.eye(Pn, dtype=bool)[None, :, None, :]
    return np.any(inside & nearer & other, axis=-1) & ok

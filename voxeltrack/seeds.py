"""Seeds for the people the poses missed: roots found from the frame's detections, for ARN to build a pose at.

In a close group JEN's root channel can hold one peak for two people 0.4-0.9 m apart, and ARN's cube there
straddles both or holds one; a person a neighbour hides from the hips down in all but two views gives JEN too
little to peak at. The detections still show them. The refinement (refine.py) asks for seeds after its passes,
with the poses it kept; the estimator (estimate.py) runs ARN and a second refinement at each. World mm throughout.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from .baselines import triangulate_people
from .io.detections import FrameDetections
from .skeleton import BONE_RANGE_MM, NUM_JOINTS, ROOT, J
from .triangulation import ViewArrays, row_norm, usable

# An upright body's neck above its root (mm; ``skeleton.BONE_RANGE_MM`` gives the spine 300-800): where a seed
# from a lone neck puts ARN's 2 m cube, which then holds a crouching body too.
NECK_ABOVE_ROOT_MM = 500.0


@dataclass(frozen=True)
class SeedRules:
    """What makes a seed (the refinement's settings, ``RefineConfig.seed_rules``). Distances in world mm."""

    min_score: float  # detections scored below this are ignored
    min_support_joints: int  # a 2D person with this many such joints is a person no pose took, if none did
    gap_mm: float  # a seed this close to a kept root (unless straddled) or to a better seed is dropped
    min_seed_score: float  # ... and so is one whose mean keypoint score x share of views is below this


def seeds(
    rig: ViewArrays,
    views: Sequence[FrameDetections],
    kept: np.ndarray,
    owner: list[np.ndarray] | None,
    rules: SeedRules,
    joint_points: Callable[[], dict[int, tuple[np.ndarray, np.ndarray]]],
    up: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Roots (S, 3) world mm, scores (S,) and triangulated poses (S, J, 3) (NaN: none) of people no kept pose (K, J, 3)
    covers, and (S,) for a lone neck's seed the seed of its person's hip (-1: none), for the estimator to run ARN at: in
    a close group JEN's root channel can hold one peak for two people 0.4-0.9 m apart. The grouped 2D people are
    associated across views and triangulated (``baselines.triangulate_people``), and so are those no pose took by
    themselves; the ungrouped candidates give their 3D hips (``triangulation.candidate_joints``), and their necks where
    ``up`` is given (the root under the neck; a neck near a kept pose's is that pose's). A seed's score is its mean
    keypoint score times the share of views behind it; seeds under ``min_seed_score``, or within ``gap_mm`` of a better
    seed, are dropped, and so are those within the gap of a kept root unless that pose straddles two people (it stands
    for the whole-person seed nearest it, and that one is farther than the gap from this; or the seed is a lone neck and
    the pose's neck another person's). ``owner``: per view the pose each 2D person went to (-1: none), if known; the 2D
    people are triangulated only where two views hold a 2D person no pose took (the association costs more than the
    rest of the refinement), all of them, since a pose straddling two people takes one of them in some views and the
    other elsewhere. The seeds' poses are ARN's and the refinement's, not
    these triangulations (unless ARN's cube strays to a neighbour, ``PoseEstimator.estimate``): on corrupted detections
    a triangulated body often breaks several bones, the refinement mends them. ``joint_points``: the frame's
    ``triangulation.candidate_joints`` per joint type, computed when first asked for."""
    empty = np.zeros((0, 3)), np.zeros(0), np.zeros((0, NUM_JOINTS, 3)), np.zeros(0, int)
    V = len(views)
    roots, scores, bodies = [], [], []
    partners: list[np.ndarray] = []  # per seed of a lone neck, its person's hip (``_hip_under``); NaN: none
    from_neck: list[np.ndarray] = []  # per seed, whether a lone neck gave it
    if owner is None:
        left = sum(len(det.people) > 0 for det in views)
    else:
        scored = [(det.people[:, :, 2] >= rules.min_score).sum(-1) >= rules.min_support_joints for det in views]
        left = sum(bool(np.any(s & (o < 0))) for s, o in zip(scored, owner, strict=True))
    if left >= 2:
        found = [triangulate_people(rig.cameras, views)]
        if owner is not None:
            # The 2D people no pose took, by themselves as well: among everyone's, the epipolar association
            # can pair a missed person's with a neighbour's and triangulate a body between the two (bench
            # groups, grouped seed 1: one person missed for 20 frames 0.45-0.6 m from another).
            rest = [FrameDetections(people=det.people[o < 0]) for det, o in zip(views, owner, strict=True)]
            found.append(triangulate_people(rig.cameras, rest))
        roots += [f.joints[:, ROOT] for f in found]
        partners += [np.full((len(f.joints), 3), np.nan) for f in found]
        from_neck += [np.zeros(len(f.joints), bool) for f in found]
        scores += [f.scores for f in found]
        bodies += [f.joints for f in found]
    num_whole = sum(map(len, roots))  # seeds of whole 2D people (the rest: lone hips)
    # Lone joints: the hips, and the neck where the space's up is known (a person the one beside them hides from
    # the hips down in all but two views still shows the neck in more: bench groups, ungrouped seed 0).
    lone = (J["l_hip"], J["r_hip"]) + ((J["neck"],) if up is not None else ())
    if any(sum(len(usable(det.candidates[j], rules.min_score)) > 0 for det in views) >= 2 for j in lone):
        by_type = joint_points()
        hips: list[np.ndarray] = []  # the lone hips seen by three views or more, before the neck
        for j in lone:
            if j not in by_type or not len(by_type[j][0]):
                continue
            points, members = by_type[j]
            score = np.zeros(members.shape)
            for v, det in enumerate(views):
                sel = members[v] >= 0
                score[v, sel] = usable(det.candidates[j], rules.min_score)[members[v, sel], 2]
            # Two rays always meet somewhere near their epipolar line: a hip only two views agree on may be a
            # phantom of two people's hips, and the pose ARN builds there a ghost (the Pose2Sim demo's back
            # corner, seen by two of its four views, had one in a quarter of the frames).
            use = (members >= 0).sum(0) >= 3
            if j == J["neck"]:  # in ``lone`` only where ``up`` is given
                # A neck is a kept pose's where one is near it; else the root under it seeds the person: its own
                # hip where one is under it (``_hip_under``), as far below as an upright body's elsewhere. A bent-over
                # body's neck is half a metre ahead of its hips: the root straight under it was a second seed,
                # beyond the gap of the hip's, and ARN's pose there the upper half of the person the hip seed's pose
                # had the legs of (bench groups, ungrouped seed 1).
                below = np.concatenate(hips) if hips else np.zeros((0, 3))
                if len(kept):  # a kept pose's hips are its own person's (ARN built the pose there)
                    below = below[row_norm(below[:, None] - kept[None, :, ROOT]).min(1) > rules.gap_mm]
                hip = _hip_under(points, use, below, np.asarray(up, dtype=np.float64))  # before kept necks go
                if len(kept):
                    use &= row_norm(points[:, None] - kept[None, :, J["neck"]]).min(1) > rules.gap_mm
                points = points - NECK_ABOVE_ROOT_MM * np.asarray(up, dtype=np.float64)
                partner = np.full((len(points), 3), np.nan)
                partner[hip >= 0] = below[hip[hip >= 0]]
                partners.append(partner[use])
                from_neck.append(np.ones(int(use.sum()), bool))
            else:
                hips.append(points[use])
                partners.append(np.full((int(use.sum()), 3), np.nan))
                from_neck.append(np.zeros(int(use.sum()), bool))
            roots.append(points[use])
            scores.append(score.sum(0)[use] / V)  # mean over the views behind it x their share
            bodies.append(np.full((int(use.sum()), NUM_JOINTS, 3), np.nan))
    if not roots:
        return empty
    whole = np.arange(sum(map(len, roots))) < num_whole
    root, score, body = np.concatenate(roots), np.concatenate(scores), np.concatenate(bodies).reshape(-1, NUM_JOINTS, 3)
    finite = np.isfinite(root).all(-1)
    root = np.where(finite[:, None], root, np.inf)
    gap = rules.gap_mm
    to_kept = row_norm(root[:, None] - kept[None, :, ROOT])  # (S, K)
    # Each kept pose stands for the whole-person seed nearest its root. Such a seed within the gap of a kept
    # pose is a second person that pose straddles when the pose stands for another, farther than the gap from
    # this one: JEN can put one root between two people 0.4 m apart, within the gap of both (Shelf close groups,
    # grouped: misses 8.6% -> 6.9%). A lone hip can be a phantom of two people's hips: the rule is not for it
    # (the court, ungrouped: MPJPE 122.7 -> 123.0 mm with it).
    nearest = np.argmin(np.where(whole[:, None], to_kept, np.inf), axis=0) if whole.any() else None  # (K,)
    allowed = np.ones(len(root), bool)  # far from every kept root, or a second person one straddles
    # A lone neck's seed is already farther than the gap from every kept pose's neck: a kept root within the gap
    # of it is that of a pose whose upper body is another person's, one straddling two (JEN's one root between
    # two people 0.4 m apart, the tree giving the pose the neighbour's neck, the person under it left without a
    # pose: bench groups, ungrouped seed 0, frames 130-148).
    neck_seed = np.concatenate(from_neck)
    for s in np.flatnonzero(~neck_seed).tolist():
        for k in np.flatnonzero(to_kept[s] <= gap):
            other = -1 if nearest is None or not whole[s] else int(nearest[k])
            allowed[s] &= other not in (-1, s) and np.linalg.norm(root[other] - root[s]) > gap
    taken: list[np.ndarray] = []
    out = []
    for i in np.argsort(-score, kind="stable"):
        if score[i] < rules.min_seed_score:
            break
        if not finite[i] or not allowed[i]:
            continue
        if taken and np.min(row_norm(np.array(taken) - root[i])) <= gap:
            continue
        taken.append(root[i])
        out.append(i)
    # A lone neck's seed and its hip's are two halves of one bent-over person: the estimator joins the poses ARN
    # builds at the two (``PoseEstimator.estimate``). Each neck takes the seed nearest its hip within the gap, one
    # no other neck gave nor took.
    hip_at = np.concatenate(partners)[out].reshape(-1, 3)
    kept_roots = root[out].reshape(-1, 3)
    pair = np.full(len(out), -1)
    free = ~np.concatenate(from_neck)[out]
    for i in np.flatnonzero(np.isfinite(hip_at).all(-1)):
        d = np.where(free, row_norm(kept_roots - hip_at[i]), np.inf)
        if d.min() <= gap:
            pair[i] = int(np.argmin(d))
            free[pair[i]] = False
    return kept_roots, score[out], body[out], pair


def _hip_under(necks: np.ndarray, seen: np.ndarray, hips: np.ndarray, up: np.ndarray) -> np.ndarray:
    """(N,) for each lone neck of ``necks`` (N, 3) world mm ``seen`` (N,) by enough views, the index into ``hips``
    (H, 3) of its own person's hip, -1 for none: the nearest hip below the neck within a spine's length, whose
    nearest such neck is this one. Each the other's nearest, so beside an upright person a second one's neck
    (hidden from the hips down) goes with no hip: the hip's own neck, straight above it, is nearer."""
    none = np.full(len(necks), -1)
    if not len(hips) or not seen.any():
        return none
    lo, hi = BONE_RANGE_MM[("neck", "mid_hip")]
    offset = necks[:, None] - hips[None]  # (N, H)
    dist = row_norm(offset)
    spine = seen[:, None] & (offset @ up > 0.0) & (dist >= lo) & (dist <= hi)
    dist = np.where(spine, dist, np.inf)
    hip = np.argmin(dist, axis=1)  # (N,)
    neck = np.argmin(dist, axis=0)  # (H,)
    paired = np.isfinite(dist[np.arange(len(necks)), hip]) & (neck[hip] == np.arange(len(necks)))
    return np.where(paired, hip, none)

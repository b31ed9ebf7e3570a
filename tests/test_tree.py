"""The refinement's kinematic tree for ungrouped candidates (``tree.py``): whose 3D joint is whose, a joint one view
sees, a person's sides, two poses crosswise."""

from dataclasses import replace

import numpy as np
import pytest

from voxeltrack.camera import project_views
from voxeltrack.io.detections import FrameDetections, ungrouped
from voxeltrack.refine import RefineConfig, refine
from voxeltrack.skeleton import BONE_RANGE_MM, JOINTS, NUM_JOINTS, J
from voxeltrack.training.synthetic import sample_poses
from voxeltrack.tree import _toward, assign_joint_points
from voxeltrack.triangulation import Inliers, ViewArrays

from .refine_scenes import (
    LEGS,
    cross_person_joints,
    exact_detections,
    one_person_left_ankle_seen_by,
    ring_cameras,
    standing_people,
    swap_sides,
)

# ARN's failure in a close group: a pose whose neck, head and one arm sit on the neighbour's (its root, JEN's peak, on
# its own person's hips).
_UPPER = [J[n] for n in ("neck", "nose", "l_shoulder", "r_shoulder", "l_elbow", "l_wrist")]


@pytest.mark.parametrize("gap_mm", [400.0, 900.0])
def test_a_pose_whose_upper_body_sits_on_the_neighbour_takes_its_own_persons_neck(gap_mm):
    # Both poses' necks on person 1's neck. 900 mm apart it is beyond a spine's length from pose 0's root; 400 mm
    # apart it is within, and the pose whose root holds it at the shorter spine takes it. Before, pose 0 took it
    # and pose 1 the neck left over, by distance alone: each pose's upper body on the other person.
    cameras = ring_cameras()
    world = standing_people([(-gap_mm / 2, 0.0), (gap_mm / 2, 0.0)])
    views = [ungrouped(v) for v in exact_detections(cameras, world)]
    arn = world.copy()
    arn[0, _UPPER] = world[1, _UPPER]
    arn[1, [J["l_knee"], J["r_knee"]]] += 40.0  # not a duplicate of pose 0
    out = refine(cameras, arn, np.array([0.9, 0.8]), views)
    assert out.keep.all()
    assert cross_person_joints(out.joints, world) == 0
    assert np.linalg.norm(out.joints[:, J["neck"]] - world[:, J["neck"]], axis=-1).max() < 5.0


@pytest.mark.parametrize("people", [1, 2])
def test_an_ungrouped_ankle_one_view_sees_takes_that_views_candidate_from_the_knee_the_views_place(people):
    # From ungrouped candidates a joint one view sees makes no 3D joint, and its lone candidate counted only where a
    # second view agreed: the ankle kept ARN's depth along the ray, 250 mm off. The knee, which every view sees,
    # is placed; the pose's shin from it points at the view's candidate, which then holds the ankle to its ray.
    # Alone, the person's ankle is the only one of its type (no 3D joint of that type at all); beside a
    # neighbour, the neighbour's ankle is one, taken by the neighbour's pose.
    cameras = ring_cameras()
    world = standing_people([(-450.0, 0.0), (450.0, 0.0)][:people])
    j = J["l_ankle"]
    hidden = np.zeros((5, people, NUM_JOINTS), bool)
    hidden[1:, 0, j] = True
    views = [ungrouped(v) for v in exact_detections(cameras, world, hidden)]
    ray = world[0, j] - cameras[0].center
    ray /= np.linalg.norm(ray)
    arn = world.copy()
    arn[0, j] += 250.0 * ray
    scores = np.array([0.9, 0.8][:people])
    out = refine(cameras, arn, scores, views)
    assert out.keep.all() and out.views[0, j] == 1
    err = np.linalg.norm(out.joints - world, axis=-1)
    assert err[0, j] < 20.0, err[0, j]
    # Off, the same scene leaves the ankle where ARN put it.
    off = refine(cameras, arn, scores, views, replace(RefineConfig(), lone_view_gate_mm=0.0))
    assert np.linalg.norm(off.joints[0, j] - world[0, j]) > 200.0


@pytest.mark.parametrize("seen_by", [5, 4])
def test_an_upper_body_two_views_swap_and_arn_mirrors_is_put_back_on_its_own_sides(seen_by):
    # A detector that has a person's sides wrong in two views (seen from behind) makes, from ungrouped candidates,
    # both labels' 3D joints at both shoulders; ARN's cube, as unsure, mirrored the upper body, and the tree took
    # the two views' joints for it, the arms following. Seen by five views, the three right ones outvote the two;
    # seen by four, the two and two tie, and the shoulders go to their own side of the hips.
    cameras = ring_cameras()
    world = standing_people([(0.0, 0.0)])
    arms = ("shoulder", "elbow", "wrist")
    upper = [J[s + n] for n in arms for s in ("l_", "r_")]
    hidden = np.zeros((5, 1, NUM_JOINTS), bool)
    hidden[seen_by:, 0, upper] = True
    views = exact_detections(cameras, world, hidden)
    for v in (0, 1):
        views[v] = FrameDetections(people=swap_sides(views[v].people, arms))
    views = [ungrouped(v) for v in views]
    arn = swap_sides(world, arms) + 20.0
    out = refine(cameras, arn, np.array([0.9]), views)
    err = np.linalg.norm(out.joints[0] - world[0], axis=-1)
    assert np.all(err[upper] < 20.0), {JOINTS[j]: round(float(err[j])) for j in upper}


def _facing(gap_mm: float) -> np.ndarray:
    """Two standing people (2, J, 3) mm facing each other along x, roots ``gap_mm`` apart."""
    pose = sample_poses(np.random.default_rng(0), 1, activities={"standing": 1.0})[0]
    across = pose[J["r_shoulder"], :2] - pose[J["l_shoulder"], :2]
    turn = np.arctan2(-1.0, 0.0) - np.arctan2(across[1], across[0])  # right shoulder towards -y: facing +x
    c, s = np.cos(turn), np.sin(turn)
    pose = pose @ np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
    back = pose * np.array([-1.0, -1.0, 1.0])  # turned half round: facing -x
    return np.stack([pose - np.array([gap_mm / 2, 0.0, 0.0]), back + np.array([gap_mm / 2, 0.0, 0.0])])


@pytest.mark.parametrize("gap_mm", [450.0, 600.0])
def test_two_poses_with_each_others_hips_get_their_own_back(gap_mm):
    # ARN's poses crosswise: each has one person's upper body and the other's hips and legs. From the neck alone
    # the tree took the hips where ARN's bones put them, a torso's reach away: the other person's. Facing the pose,
    # those hips are on its other shoulder's side.
    cameras = ring_cameras()
    world = _facing(gap_mm)
    views = [ungrouped(v) for v in exact_detections(cameras, world)]
    arn = world.copy()
    arn[0, LEGS], arn[1, LEGS] = world[1, LEGS], world[0, LEGS]
    out = refine(cameras, arn, np.array([0.9, 0.8]), views)
    assert out.keep.all()
    assert cross_person_joints(out.joints, world) == 0
    assert np.linalg.norm(out.joints - world, axis=-1).max() < 5.0


def test_a_pose_holding_a_neighbours_shoulder_is_given_its_own_hips():
    # Person 1, facing person 0 a step away, has no pose; ARN put pose 0's left shoulder on theirs, so the shoulders
    # the tree places no longer straddle the neck, and pose 0's own left hip is nearer its right shoulder than its
    # left: the side test must not turn it away for the neighbour's (the tree's own choice; the solve that follows
    # happens to mend this one).
    cameras = ring_cameras()
    world = _facing(200.0)
    views = [ungrouped(v) for v in exact_detections(cameras, world)]
    arn = world[:1].copy()
    arn[0, J["l_shoulder"]] = world[1, J["l_shoulder"]]
    V = len(cameras)
    obs, weight = np.full((V, 1, NUM_JOINTS, 2), np.nan), np.zeros((V, 1, NUM_JOINTS))
    none, seen = np.zeros((V, 1, NUM_JOINTS), bool), np.ones((V, 1, NUM_JOINTS), bool)
    rules = RefineConfig().tree_rules
    found, _, _ = assign_joint_points(ViewArrays.of(cameras), views, obs, weight, none, arn, seen, rules, {})
    hips = [J["l_hip"], J["r_hip"]]
    own = project_views(cameras, world[0, hips])[0]  # (V, 2, 2)
    assert found[0, hips].all()
    assert np.abs(obs[:, 0, hips] - own).max() < 1e-6


def _crossed_ankle():
    # Occlusion leaves the ankle to views 0 and 1, weakly scored; a false detection in view 2, scored higher, lies
    # on view 0's ray 450 mm nearer the camera, a shin's length from the knee. Both pairs meet; the 3D joints
    # take a candidate once, by views and then score, so the crossing took view 0's and the person's own pair was
    # never made; the tree, finding nothing near the pose's ankle, gave it the crossing in its second round. The
    # pose's own two views, one of them the crossing's, now place it first.
    cameras, world, j, views = one_person_left_ankle_seen_by((0, 1))
    for v in (0, 1):
        views[v].people[0, j, 2] = 0.4
    ray = world[0, j] - cameras[0].center
    ray /= np.linalg.norm(ray)
    false = world[0, j] - 450.0 * ray
    lo, hi = BONE_RANGE_MM[("l_knee", "l_ankle")]
    assert lo < np.linalg.norm(false - world[0, J["l_knee"]]) < hi  # the crossing is a plausible bone from the knee
    views = [ungrouped(v) for v in views]
    seen = project_views(cameras[2:3], false[None])[0][0, 0]
    views[2].candidates[j] = np.concatenate([views[2].candidates[j], [[seen[0], seen[1], 0.9]]])
    return cameras, world, views


def test_an_ankle_two_views_see_is_not_lost_to_a_crossing_that_took_one_of_its_candidates():
    cameras, world, views = _crossed_ankle()
    j = J["l_ankle"]
    arn = world.copy()
    arn[0, j] += 30.0
    out = refine(cameras, arn, np.array([0.9]), views)
    assert out.keep.all()
    assert np.linalg.norm(out.joints[0, j] - world[0, j]) < 20.0


def test_a_poses_own_pair_is_placed_but_does_not_count_as_its_support():
    # Two candidates that meet by chance make as good a pair: an own pair vouching for support turned ghosts into
    # poses (Campus close groups, ungrouped: ghosts 3.4 -> 6.9%; the court 1.0 -> 5.0%).
    cameras, world, views = _crossed_ankle()
    j = J["l_ankle"]
    arn = world.copy()
    arn[0, j] += 30.0
    V = len(cameras)
    obs, weight = np.full((V, 1, NUM_JOINTS, 2), np.nan), np.zeros((V, 1, NUM_JOINTS))
    none, seen = np.zeros((V, 1, NUM_JOINTS), bool), np.ones((V, 1, NUM_JOINTS), bool)
    rules = RefineConfig().tree_rules
    found, _, paired = assign_joint_points(ViewArrays.of(cameras), views, obs, weight, none, arn, seen, rules, {})
    assert found[0, j] and paired[0, j]
    assert paired.sum() == 1  # the joints the views' 3D joints place still count


def test_a_pose_whose_hidden_ankle_arn_put_on_the_neighbours_leaves_it_to_them_by_its_other_shin():
    # A smaller person beside a taller one; the smaller one's right ankle no view sees, and ARN put it on the
    # taller one's, whose own pose ARN put 150 mm off it: the Hungarian gave the ankle to the pose it was nearest,
    # the neighbour's, a shin's range from its knee but a third longer than its other shin.
    cameras = ring_cameras()
    world = standing_people([(0.0, 0.0), (300.0, 0.0)])
    feet = world[1, J["mid_hip"]] * np.array([1.0, 1.0, 0.0])
    world[1] = feet + 0.8 * (world[1] - feet)
    j = J["r_ankle"]
    shin = np.linalg.norm(world[1, J["l_knee"]] - world[1, J["l_ankle"]])
    reach = np.linalg.norm(world[1, J["r_knee"]] - world[0, j])
    lo, hi = BONE_RANGE_MM[("r_knee", "r_ankle")]
    assert lo < reach < hi and reach > 1.3 * shin
    hidden = np.zeros((5, 2, NUM_JOINTS), bool)
    hidden[:, 1, j] = True
    views = [ungrouped(v) for v in exact_detections(cameras, world, hidden)]
    arn = world.copy()
    arn[1, j] = world[0, j]
    arn[0, j] = world[0, j] + np.array([-150.0, 0.0, 0.0])
    V = len(cameras)
    obs, weight = np.full((V, 2, NUM_JOINTS, 2), np.nan), np.zeros((V, 2, NUM_JOINTS))
    none, seen = np.zeros((V, 2, NUM_JOINTS), bool), np.ones((V, 2, NUM_JOINTS), bool)
    rules = RefineConfig().tree_rules
    found, _, _ = assign_joint_points(ViewArrays.of(cameras), views, obs, weight, none, arn, seen, rules, {})
    assert found[0, j] and not found[1, j]
    own = project_views(cameras, world[0, j][None])[0][:, 0]  # (V, 2)
    assert np.abs(obs[:, 0, j] - own).max() < 1e-6


@pytest.mark.parametrize("side", ["r", "l"])
def test_an_ankle_one_view_sees_hangs_by_the_other_shin_where_arns_shin_points_at_the_other_ankle(side):
    # One view sees the ankle; ARN put it on the other one, so its shin from the knee the views place points there
    # and the view's ray passes far from it: the ankle kept ARN's. The other shin as placed points at the ray, the
    # left one's too, although the tree places the left side first (so only once it has placed both).
    cameras = ring_cameras()
    world = standing_people([(0.0, 0.0)])
    other = "l" if side == "r" else "r"
    j, k = J[side + "_ankle"], J[side + "_knee"]
    hidden = np.zeros((5, 1, NUM_JOINTS), bool)
    hidden[1:, 0, j] = True
    views = [ungrouped(v) for v in exact_detections(cameras, world, hidden)]
    arn = world.copy()
    arn[0, j] = world[0, J[other + "_ankle"]] + np.array([0.0, 0.0, 30.0])
    ray = world[0, j] - cameras[0].center
    ray /= np.linalg.norm(ray)
    off = arn[0, j] - cameras[0].center
    gap = np.linalg.norm(off - (off @ ray) * ray)  # ARN's ankle from the view's ray
    assert gap > RefineConfig().lone_view_gate_mm
    out = refine(cameras, arn, np.array([0.9]), views)
    assert out.keep.all()
    assert np.linalg.norm(out.joints[0, j] - world[0, j]) < 20.0
    assert np.linalg.norm(out.joints[0, k] - world[0, k]) < 5.0


def test_the_own_pairs_ray_bound_keeps_every_ray_that_can_meet_the_joint_and_drops_the_far_ones():
    # ``_toward`` decides which candidates ``_own_pair`` triangulates at all. Rays through points on the sphere
    # of the joint gate around the expected joint, pushed sideways by just under the reprojection gate, are the
    # farthest it must keep; a ray a metre and a half to the side of the joint must go, or the bound saves nothing.
    rng = np.random.default_rng(3)
    cameras = ring_cameras()
    rig = ViewArrays.of(cameras)
    cfg = RefineConfig().tree_rules
    gate = Inliers(30.0, 6.0)
    expected = np.array([[300.0, -200.0, 900.0], [-900.0, 400.0, 1200.0]])
    wanted = np.array([True, False])
    for v, camera in enumerate(cameras):
        d = rng.normal(size=(200, 3))
        X = expected[0] + 0.999 * cfg.joint_gate_mm * d / np.linalg.norm(d, axis=1, keepdims=True)
        cam = X @ camera.R.T + camera.t
        x = cam[:, :2] / cam[:, 2:]
        side = rng.normal(size=(200, 2))
        x += 0.999 * gate.gate(rig.focal[v], cam[:, 2])[:, None] * side / np.linalg.norm(side, axis=1, keepdims=True)
        far = expected[0] + np.array([1500.0, 0.0, 0.0]) @ np.linalg.qr(rng.normal(size=(3, 3)))[0]
        far_cam = far @ camera.R.T + camera.t
        x = np.vstack([x, far_cam[:2] / far_cam[2]])
        pixels = x @ camera.K[:2, :2].T + camera.K[:2, 2]
        near = _toward(rig, v, pixels, expected, wanted, gate, cfg)
        assert near[:-1, 0].all()
        assert not near[-1, 0]
        assert not near[:, 1].any()  # a pose that wants no joint here


@pytest.mark.parametrize("gap_mm", [200.0, 250.0])
def test_two_poses_whose_knees_sit_on_one_knee_get_each_their_own_by_the_thigh_their_spine_implies(gap_mm):
    # Both poses' left knees on person 1's (pose 1's a millimetre towards person 0's): by distance the costs tie,
    # and the match gave person 0's pose person 1's knee and person 1's pose person 0's, each a thigh longer than
    # the one its spine implies. Before, both knees crossed (the ankles following them down the tree).
    cameras = ring_cameras()
    world = standing_people([(0.0, 0.0), (gap_mm, 0.0)])
    views = [ungrouped(v) for v in exact_detections(cameras, world)]
    k = J["l_knee"]
    arn = world.copy()
    arn[0, k] = world[1, k]
    arn[1, k] = world[1, k] + (world[0, k] - world[1, k]) / np.linalg.norm(world[0, k] - world[1, k])
    out = refine(cameras, arn, np.array([0.9, 0.8]), views)
    assert out.keep.all()
    assert cross_person_joints(out.joints, world) == 0
    assert np.linalg.norm(out.joints[:, k] - world[:, k], axis=-1).max() < 5.0


@pytest.mark.parametrize("crossing", [False, True])
def test_an_arm_two_views_swap_and_one_view_has_right_takes_the_other_sides_joints_its_shoulder_reaches(crossing):
    # Two views have a person's elbows and wrists left for right, one view has them right and the other two see
    # no arm: the swapped views' pair makes the only 3D joint at each elbow and wrist, labelled for the other side,
    # and the right view's candidates alone make none, so the views' majority has no pair to judge. ARN's cube had the
    # arms mirrored. Each elbow's 3D joint is beyond an upper arm's reach from the shoulder of its label, which the
    # tree placed, and within it from the other shoulder; the right view's label vouches for it there. With a
    # crossing, a false candidate in a view that sees no arm meets the right view's left elbow 600 mm behind it, out
    # of the upper arm's reach: that candidate still vouches.
    cameras = ring_cameras()
    world = standing_people([(0.0, 0.0)])
    arms = ("elbow", "wrist")
    limbs = [J[s + n] for n in arms for s in ("l_", "r_")]
    hidden = np.zeros((5, 1, NUM_JOINTS), bool)
    hidden[np.ix_([2, 4], [0], limbs)] = True
    views = exact_detections(cameras, world, hidden)
    for v in (0, 1):
        views[v] = FrameDetections(people=swap_sides(views[v].people, arms))
    views = [ungrouped(v) for v in views]
    if crossing:
        ray = world[0, J["l_elbow"]] - cameras[3].center
        behind = world[0, J["l_elbow"]] + 600.0 * ray / np.linalg.norm(ray)
        false = project_views([cameras[2]], behind[None])[0][0]
        views[2].candidates[J["l_elbow"]] = np.concatenate([views[2].candidates[J["l_elbow"]], [[*false[0], 0.9]]])
    cross = np.linalg.norm(world[0, J["r_shoulder"]] - world[0, J["l_elbow"]])
    assert cross > BONE_RANGE_MM[("r_shoulder", "r_elbow")][1]  # the scene's premise
    arn = swap_sides(world, arms) + 20.0
    out = refine(cameras, arn, np.array([0.9]), views)
    err = np.linalg.norm(out.joints[0] - world[0], axis=-1)
    assert np.all(err[limbs] < 20.0), {JOINTS[j]: round(float(err[j])) for j in limbs}

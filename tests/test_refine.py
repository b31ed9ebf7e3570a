"""Refinement from 2D detections: whose detection is whose, consensus triangulation, ghosts and duplicates."""

from dataclasses import replace

import numpy as np
import pytest

from voxeltrack.camera import project_views
from voxeltrack.io.detections import FrameDetections, ungrouped
from voxeltrack.refine import RefineConfig, _seeds, join_halves, refine
from voxeltrack.seeds import NECK_ABOVE_ROOT_MM
from voxeltrack.skeleton import BONE_RANGE_MM, FLIP, JOINTS, NUM_JOINTS, J, plausible_bones
from voxeltrack.training.synthetic import sample_poses
from voxeltrack.triangulation import ViewArrays

from .refine_scenes import (
    LEGS,
    cross_person_joints,
    exact_detections,
    one_person_left_ankle_seen_by,
    ring_cameras,
    standing_people,
    swap_sides,
)


@pytest.mark.parametrize("grouping", ["grouped", "ungrouped"])
def test_close_pair_with_occluded_views_recovered_without_cross_person_joints(grouping):
    cameras = ring_cameras()
    world = standing_people([(-250.0, 0.0), (250.0, 0.0)])  # roots 0.5 m apart
    hidden = np.zeros((5, 2, NUM_JOINTS), bool)
    hidden[:3, 1, [J["r_wrist"], J["r_elbow"], J["r_knee"], J["r_ankle"]]] = True  # person 1 hidden in 3 views
    views = exact_detections(cameras, world, hidden)
    if grouping == "ungrouped":
        views = [ungrouped(v) for v in views]
    # ARN's failure mode: person 1's hidden right arm pulled onto person 0's, and both poses 100 mm off.
    arn = world + np.array([100.0, 0.0, 0.0])
    arn[1, [J["r_wrist"], J["r_elbow"]]] = world[0, [J["r_wrist"], J["r_elbow"]]] + 30.0
    out = refine(cameras, arn, np.array([0.9, 0.8]), views)
    assert out.keep.all()
    assert cross_person_joints(out.joints, world) == 0
    err = np.linalg.norm(out.joints - world, axis=-1)
    seen = (~hidden).sum(0) >= 2  # (P, J) joints at least two views detect
    assert np.all(err[seen] < 5.0), err


def test_consensus_ignores_a_swapped_view():
    cameras = ring_cameras()
    world = standing_people([(0.0, 0.0)])
    views = exact_detections(cameras, world)
    l, r = J["l_wrist"], J["r_wrist"]
    people = views[0].people.copy()
    people[0, [l, r]] = people[0, [r, l]]  # left and right wrist swapped in one view of five
    views[0] = FrameDetections(people=people)
    out = refine(cameras, world + 50.0, np.array([0.9]), views)
    assert np.linalg.norm(out.joints[0] - world[0], axis=-1).max() < 5.0


def test_duplicate_pose_is_suppressed():
    cameras = ring_cameras()
    world = standing_people([(0.0, 0.0), (1500.0, 0.0)])
    views = exact_detections(cameras, world)
    arn = np.concatenate([world, world[:1] + 60.0])  # a second peak on person 0
    out = refine(cameras, arn, np.array([0.9, 0.8, 0.5]), views)
    assert out.keep.tolist() == [True, True, False]


@pytest.mark.parametrize("grouping", ["grouped", "ungrouped"])
def test_ghost_without_detections_is_dropped(grouping):
    cameras = ring_cameras()
    world = standing_people([(0.0, 0.0), (1200.0, 0.0)])
    views = exact_detections(cameras, world)
    if grouping == "ungrouped":
        views = [ungrouped(v) for v in views]
    ghost = world[:1] + np.array([600.0, 900.0, 0.0])  # where rays of the two people's blobs might cross
    out = refine(cameras, np.concatenate([world, ghost]), np.array([0.9, 0.8, 0.7]), views)
    assert out.keep.tolist() == [True, True, False]
    # ... and handed back apart, as an unsupported pose (a tracker may let it continue a track, not start one).
    assert out.weak.tolist() == [False, False, True] and out.weak_joints.shape == (1, *world.shape[1:])


def test_unsupported_poses_are_handed_back_only_apart_from_the_kept_and_from_each_other():
    from voxeltrack.refine import unsupported_apart

    body = standing_people([(0.0, 0.0)])[0]
    world = np.stack([body + np.array([x, y, 0.0]) for x, y in ((0, 0), (0, 100), (3000, 0), (3000, 80), (6000, 0))])
    kept = np.array([True, False, False, False, False])
    unsupported = ~kept
    rank = np.array([0.1, 0.9, 0.5, 0.6, 0.4])  # a kept pose outranks any unsupported one, whatever its score
    apart = unsupported_apart(world, rank, kept, unsupported, 150.0)
    # on the kept person: no; of two twins the higher-ranked; alone: yes
    assert apart.tolist() == [False, False, False, True, True]


def test_no_detections_keeps_arn_joints_when_support_is_not_required():
    cameras = ring_cameras()
    world = standing_people([(0.0, 0.0)])
    empty = [FrameDetections() for _ in cameras]
    cfg = RefineConfig(min_support_views=0)
    out = refine(cameras, world, np.array([0.9]), empty, cfg)
    assert out.keep.tolist() == [True]
    np.testing.assert_allclose(out.joints, world)
    assert not out.views.any()


@pytest.mark.parametrize("grouping", ["grouped", "ungrouped"])
def test_person_without_a_pose_is_seeded_from_the_detections(grouping):
    cameras = ring_cameras()
    world = standing_people([(-350.0, 0.0), (350.0, 0.0)])
    views = exact_detections(cameras, world)
    if grouping == "ungrouped":
        views = [ungrouped(v) for v in views]
    # JEN gave one root peak for the pair: ARN has a pose for person 0 only.
    out = refine(cameras, world[:1] + 20.0, np.array([0.9]), views)
    assert out.keep.tolist() == [True]
    assert len(out.seeds) == 1
    # A seed is a root for ARN: the mid-hip (grouped) or a hip (ungrouped), within a hip's width.
    assert np.linalg.norm(out.seeds[0] - world[1, J["mid_hip"]]) < 150.0
    assert out.seed_scores[0] > RefineConfig().recover_min_score
    # Grouped 2D people give the seed's body too (the estimator's start where ARN's cube strays), lone hips none.
    if grouping == "grouped":
        assert np.median(np.linalg.norm(out.seed_joints[0] - world[1], axis=-1)) < 30.0
    else:
        assert np.isnan(out.seed_joints).all()
    off = refine(cameras, world[:1] + 20.0, np.array([0.9]), views, RefineConfig(recover_missed=False))
    assert len(off.seeds) == 0
    # Nobody without a pose: no seed.
    both = refine(cameras, world + 20.0, np.array([0.9, 0.8]), views)
    assert both.keep.all() and len(both.seeds) == 0


def test_second_person_under_a_pose_between_two_is_seeded():
    cameras = ring_cameras()
    world = standing_people([(-225.0, 0.0), (225.0, 0.0)])  # roots 0.45 m apart
    views = exact_detections(cameras, world)  # grouped: lone hips keep the plain gap (``_seeds``)
    # JEN's one root between the two, nearer person 0 (within the seeds' gap of both): the pose stands for
    # person 0, and person 1 is seeded.
    mid = world[:, J["mid_hip"]]
    between = world[:1] - mid[0] + (0.6 * mid[0] + 0.4 * mid[1])
    rig = ViewArrays.of(cameras)
    cfg = RefineConfig()
    assert np.linalg.norm(between[0, J["mid_hip"]] - world[:, J["mid_hip"]], axis=-1).max() < cfg.recover_gap_mm
    seeds = _seeds(rig, views, between, None, cfg, {})[0]
    assert len(seeds) == 1
    assert np.linalg.norm(seeds[0] - world[1, J["mid_hip"]]) < 150.0
    # Poses on both people: no seed.
    assert len(_seeds(rig, views, world, None, cfg, {})[0]) == 0


def test_a_person_hidden_from_the_hips_down_is_seeded_from_the_neck():
    cameras = ring_cameras()
    world = standing_people([(-1000.0, 0.0), (1000.0, 0.0)])
    hidden = np.zeros((5, 2, NUM_JOINTS), bool)
    hidden[:3, 1, [J["l_hip"], J["r_hip"], J["mid_hip"]]] = True  # person 1's hips in two views only
    views = [ungrouped(v) for v in exact_detections(cameras, world, hidden)]
    rig = ViewArrays.of(cameras)
    cfg = RefineConfig()
    # A pose for person 0 only: lone hips seen twice seed nothing, the neck seen five times seeds person 1.
    assert len(_seeds(rig, views, world[:1], None, cfg, {})[0]) == 0
    seeds = _seeds(rig, views, world[:1], None, cfg, {}, np.array([0.0, 0.0, 1.0]))[0]
    assert len(seeds) == 1
    assert np.linalg.norm(seeds[0] - world[1, J["mid_hip"]]) < 200.0
    # Person 1's pose kept too: its neck is taken, no seed.
    assert len(_seeds(rig, views, world, None, cfg, {}, np.array([0.0, 0.0, 1.0]))[0]) == 0


def _bent_over_and_neighbour():
    """A deeply bent person (neck 0.49 m ahead of the hips) and an upright one 0.8 m away, and their ungrouped
    detections in five views."""
    cameras = ring_cameras()
    bent = sample_poses(np.random.default_rng(3), 4, activities={"bending": 1.0})[:1]
    upright = standing_people([(0.0, 0.0)])[0] + np.array([0.0, -800.0, 0.0])
    world = np.concatenate([bent, upright[None]])
    return cameras, world, [ungrouped(v) for v in exact_detections(cameras, world)]


def test_a_bent_over_persons_neck_seed_and_hip_seed_are_paired_as_halves():
    # The root an upright body would have under the neck is beyond the seeds' gap from the hips, so both seed,
    # and ARN's poses there are the person's upper half and its legs: two tracks for one person (bench groups,
    # ungrouped seed 1). The neck's seed names the hip's, for the estimator to join the two.
    cameras, world, views = _bent_over_and_neighbour()
    under = world[0, J["neck"]] - np.array([0.0, 0.0, NECK_ABOVE_ROOT_MM])
    hips = world[0, [J["l_hip"], J["r_hip"]]]
    assert np.linalg.norm(under - hips, axis=-1).min() > RefineConfig().recover_gap_mm
    rig = ViewArrays.of(cameras)
    seeds, _, _, halves = _seeds(rig, views, world[1:], None, RefineConfig(), {}, np.array([0.0, 0.0, 1.0]))
    assert len(seeds) == 2
    neck = int(np.argmin(np.linalg.norm(seeds - under, axis=-1)))
    assert np.linalg.norm(seeds[neck] - under) < 50.0
    assert halves[neck] == 1 - neck and halves[1 - neck] == -1
    assert np.linalg.norm(seeds[1 - neck] - world[0, J["mid_hip"]]) < 200.0
    # Its neck seen by two views only: the hips alone seed it, nothing to pair.
    hidden = np.zeros((5, 2, NUM_JOINTS), bool)
    hidden[:3, 0, J["neck"]] = True
    views = [ungrouped(v) for v in exact_detections(cameras, world, hidden)]
    seeds, _, _, halves = _seeds(rig, views, world[1:], None, RefineConfig(), {}, np.array([0.0, 0.0, 1.0]))
    assert len(seeds) == 1 and halves.tolist() == [-1]


def test_halves_of_one_person_are_joined_into_one_pose():
    _, world, _ = _bent_over_and_neighbour()
    legs = [J[n] for n in ("mid_hip", "l_hip", "r_hip", "l_knee", "l_ankle", "r_knee", "r_ankle")]
    upper, lower = world[0].copy(), world[0].copy()
    upper[legs] += np.array([-400.0, 0.0, -350.0])  # ARN's legs under the neck seed's root
    lower[[j for j in range(NUM_JOINTS) if j not in legs]] += np.array([-450.0, 0.0, 350.0])
    views = np.array([[3] * NUM_JOINTS, [4] * NUM_JOINTS, [5] * NUM_JOINTS])
    joints, used, remain = join_halves(np.stack([world[1], upper, lower]), views, np.array([1]), np.array([2]))
    assert remain.tolist() == [True, True, False]
    assert np.allclose(joints[remain], world[[1, 0]], atol=1.0)
    assert used[1, J["neck"]] == 4 and used[1, J["l_ankle"]] == 5


@pytest.mark.parametrize("gap_mm", [400.0, 450.0])
def test_a_neck_beside_a_neighbours_hips_still_seeds_its_own_person(gap_mm):
    # Neither of two close people has a pose; person 1 is hidden from the hips down. Their neck is within a
    # spine's length of person 0's hips, but person 0's own neck, straight above them, is nearer: the hips seed
    # person 0, the neck person 1, and the two are no halves of one person.
    cameras = ring_cameras()
    world = standing_people([(-gap_mm / 2, 0.0), (gap_mm / 2, 0.0)])
    hidden = np.zeros((5, 2, NUM_JOINTS), bool)
    hidden[:3, 1, [J["l_hip"], J["r_hip"], J["mid_hip"]]] = True  # person 1's hips in two views only
    views = [ungrouped(v) for v in exact_detections(cameras, world, hidden)]
    hips = world[0, [J["l_hip"], J["r_hip"]]]
    assert np.linalg.norm(world[1, J["neck"]] - hips, axis=-1).min() < BONE_RANGE_MM[("neck", "mid_hip")][1]
    up = np.array([0.0, 0.0, 1.0])
    seeds, _, _, halves = _seeds(ViewArrays.of(cameras), views, world[:0], None, RefineConfig(), {}, up)
    assert len(seeds) == 2 and halves.tolist() == [-1, -1]
    near = np.linalg.norm(seeds[:, None] - world[None, :, J["mid_hip"]], axis=-1)  # (seeds, people)
    assert np.sort(near.argmin(0)).tolist() == [0, 1] and near.min(0).max() < 200.0


def _split(det: FrameDetections, row: int) -> FrameDetections:
    """``det`` with 2D person ``row`` split into an upper-body person and a legs person (appended)."""
    people = det.people.copy()
    legs = np.zeros_like(people[row])
    legs[LEGS] = people[row, LEGS]
    people[row, LEGS, 2] = 0.0
    return FrameDetections(people=np.concatenate([people, legs[None]]), candidates=det.candidates)


def test_a_person_split_in_two_by_the_detector_is_one_pose_with_its_legs_from_both_pieces():
    cameras = ring_cameras()
    world = standing_people([(-600.0, 0.0), (0.0, 0.0), (600.0, 0.0)])  # roots 0.6 m apart
    # Person 1 is occluded: its legs are seen only in views 0 and 1, and there the detector splits it.
    hidden = np.zeros((5, 3, NUM_JOINTS), bool)
    hidden[2:, 1, LEGS] = True
    views = exact_detections(cameras, world, hidden)
    views[0], views[1] = _split(views[0], 1), _split(views[1], 1)
    # ARN's poses 80 mm off, person 1's legs 150 mm off (hidden in most views).
    arn = world + np.array([80.0, 0.0, 0.0])
    arn[1, LEGS] += np.array([0.0, 150.0, 0.0])
    out = refine(cameras, arn, np.array([0.9, 0.8, 0.7]), views)
    assert out.keep.all() and len(out.seeds) == 0  # one pose per person, the legs piece seeds nothing
    assert cross_person_joints(out.joints, world) == 0
    err = np.linalg.norm(out.joints - world, axis=-1)
    assert np.all(err[1, LEGS] < 5.0), err[1, LEGS]  # the legs solved from the two split views
    assert np.all(err < 5.0), err


def test_pose_with_its_legs_left_for_right_is_relabelled_by_the_views():
    # ARN's cube now and then puts a person's legs left for right; every view's 2D person says otherwise. The old
    # per-view repair 'put back' each 2D person to agree with the pose: a consistent, well supported, wrong pose.
    cameras = ring_cameras()
    world = standing_people([(0.0, 0.0)])
    views = exact_detections(cameras, world)
    arn = swap_sides(world, ("hip", "knee", "ankle")) + 20.0
    out = refine(cameras, arn, np.array([0.9]), views)
    assert np.linalg.norm(out.joints[0] - world[0], axis=-1).max() < 5.0


def test_a_shin_swapped_in_one_view_is_put_back():
    from voxeltrack.sides import unswap

    cameras = ring_cameras()
    world = standing_people([(0.0, 0.0)])
    person = exact_detections(cameras, world)[0].people[0]
    projected = person[:, :2].copy()
    swapped = swap_sides(person, ("knee", "ankle"))
    trusted = np.ones((1, NUM_JOINTS), bool)
    assert np.allclose(unswap(swapped[None], projected[None], trusted, 0.05)[0], person)
    assert np.allclose(unswap(person[None], projected[None], trusted, 0.05)[0], person)


def test_refinement_of_a_mirrored_scene_is_the_mirror_image():
    # The world reflected through the plane x = 0, the cameras with it and left and right relabelled: every view
    # sees the same pixels, so a refinement that treats both sides alike gives the mirror image of its result.
    rng = np.random.default_rng(3)
    cameras = ring_cameras()
    world = standing_people([(-300.0, 0.0), (400.0, 250.0)])
    hidden = rng.random((5, 2, NUM_JOINTS)) < 0.25
    views = exact_detections(cameras, world, hidden)
    noisy = []
    for v in views:
        people = v.people.copy()
        people[..., :2] += rng.normal(0.0, 2.0, people[..., :2].shape)
        noisy.append(FrameDetections(people=people))
    people = noisy[1].people.copy()
    people[0] = swap_sides(people[0], ("shoulder", "elbow", "wrist"))  # one view reports an arm left for right
    noisy[1] = FrameDetections(people=people)
    arn = world + rng.normal(0.0, 40.0, world.shape)
    arn[1] = swap_sides(arn[1], ("hip", "knee", "ankle"))

    A = np.diag([-1.0, 1.0, 1.0])  # x -> -x; the cameras' R @ A has determinant -1, which projection allows
    flip = np.array(FLIP)
    mirrored_cameras = [replace(c, R=c.R @ A) for c in cameras]
    mirrored_views = [FrameDetections(people=v.people[:, flip]) for v in noisy]
    scores = np.array([0.9, 0.8])
    out = refine(cameras, arn, scores, noisy)
    mirrored = refine(mirrored_cameras, (arn @ A)[:, flip], scores, mirrored_views)
    assert out.keep.all() and mirrored.keep.all()
    assert np.abs((mirrored.joints @ A)[:, flip] - out.joints).max() < 1e-3
    assert np.linalg.norm(out.joints - world, axis=-1).max() < 60.0


def test_three_weak_views_of_a_joint_outvote_two_confident_ones_elsewhere():
    # Grouped detectors on close groups: two views report a neighbour's wrist with confidence (it is in front),
    # three report the person's own, occluded, weakly. The most inlier views win, not the most weight.
    cameras = ring_cameras()
    world = standing_people([(0.0, 0.0)])
    j = J["l_wrist"]
    elsewhere = world[0, j] + np.array([0.0, 0.0, 250.0])  # where the neighbour's wrist is
    views = exact_detections(cameras, world)
    for v, det in enumerate(views):
        people = det.people.copy()
        if v >= 3:
            people[0, j] = [*project_views([cameras[v]], elsewhere[None])[0][0, 0], 1.0]
        else:
            people[0, j, 2] = 0.3
        views[v] = FrameDetections(people=people)
    arn = world + 150.0
    err = {
        rule: np.linalg.norm(
            refine(cameras, arn, np.array([0.9]), views, RefineConfig(views_first=rule)).joints[0, j] - world[0, j]
        )
        for rule in (True, False)
    }
    assert err[True] < 5.0 and err[False] > 100.0, err


def test_a_joint_repeating_a_nearer_persons_is_not_taken():
    # A grouping detector hands a hidden wrist the one in front: in the three views where person 0 stands
    # before person 1, person 1's 2D person has person 0's left wrist. Those three agree with each other, the
    # two views that see person 1's own wrist only with each other.
    cameras = ring_cameras()
    world = standing_people([(400.0, 0.0), (-400.0, 0.0)])  # person 0 nearer cameras 0, 1 and 4
    j = J["l_wrist"]
    views = exact_detections(cameras, world)
    for v in (0, 1, 4):
        people = views[v].people.copy()
        mine = np.argmin(
            np.linalg.norm(
                people[:, J["neck"], :2] - project_views([cameras[v]], world[1, J["neck"]][None])[0][0, 0], axis=-1
            )
        )
        front = 1 - mine
        people[mine, j] = people[front, j] + [1.0, -1.0, 0.0]
        views[v] = FrameDetections(people=people)
    arn = world + 150.0
    err = {
        rule: np.linalg.norm(
            refine(cameras, arn, np.array([0.9, 0.8]), views, RefineConfig(drop_repeated=rule)).joints[1, j]
            - world[1, j]
        )
        for rule in (True, False)
    }
    assert err[True] < 5.0 and err[False] > 100.0, err


def test_a_joint_one_view_sees_keeps_its_bone_from_the_parent_the_views_place():
    # A hidden ankle only one view detects lies on that view's ray; its depth along the ray is a guess. ARN's
    # whole pose sits 300 mm off along that ray, its ankle 100 mm more: its own ankle depth would stay 400 mm
    # off, its shin from the knee four views place 100 mm; the other shin, which the views place, is as long.
    cameras, world, j, views = one_person_left_ankle_seen_by((0,))
    ray = world[0, j] - cameras[0].center
    ray /= np.linalg.norm(ray)
    arn = world + 300.0 * ray
    arn[0, j] += 100.0 * ray
    out = refine(cameras, arn, np.array([0.9]), views)
    assert out.views[0, j] == 1
    err = np.linalg.norm(out.joints[0] - world[0], axis=-1)
    assert err[j] < 5.0 and err[J["l_knee"]] < 5.0, err


def test_a_shin_no_view_sees_follows_its_knee_rather_than_holding_it_back():
    # ARN put the left leg 350 mm off (on a neighbour's, say); every view sees the knee, none the ankle. The
    # solved knee and ARN's ankle make the shin too long, and putting ARN's knee back would mend it (its thigh
    # stays plausible): the unseen ankle is the one to move, hung from the knee the views place.
    cameras = ring_cameras()
    world = standing_people([(0.0, 0.0)])
    hidden = np.zeros((5, 1, NUM_JOINTS), bool)
    hidden[:, 0, J["l_ankle"]] = True
    arn = world.copy()
    arn[0, [J["l_knee"], J["l_ankle"]]] += np.array([350.0, 0.0, 0.0])
    out = refine(cameras, arn, np.array([0.9]), exact_detections(cameras, world, hidden))
    err = np.linalg.norm(out.joints[0] - world[0], axis=-1)
    assert out.views[0, J["l_ankle"]] == 0
    assert err[J["l_knee"]] < 5.0 and err[J["l_ankle"]] < 5.0, err


def test_an_elbow_no_view_sees_is_put_between_its_shoulder_and_wrist():
    # The views place the shoulder and the wrist; ARN's elbow, which none sees, sits 400 mm off and breaks the
    # forearm. It moves to the nearest point that gives both its bones a plausible length.
    cameras = ring_cameras()
    world = standing_people([(0.0, 0.0)])
    j = J["l_elbow"]
    hidden = np.zeros((5, 1, NUM_JOINTS), bool)
    hidden[:, 0, j] = True
    arn = world.copy()
    arn[0, j] += np.array([0.0, 0.0, -400.0])
    assert not plausible_bones(arn[0]).all()
    out = refine(cameras, arn, np.array([0.9]), exact_detections(cameras, world, hidden))
    assert plausible_bones(out.joints[0]).all()
    assert np.linalg.norm(out.joints[0, j] - world[0, j]) < 200.0


def _seen_once_at_the_other_place(cameras, world, joint: str, parent: str, view: int):
    """One person's ``joint`` hidden in every view but ``view`` (the mask (V, 1, J)), and the other of the two
    places on that view's ray that give the bone from ``parent`` its mirror bone's length (the wrong one)."""
    j, k = J[joint], J[parent]
    hidden = np.zeros((len(cameras), 1, NUM_JOINTS), bool)
    hidden[[u for u in range(len(cameras)) if u != view], 0, j] = True
    start, centre = world[0, k], cameras[view].center
    ray = (world[0, j] - centre) / np.linalg.norm(world[0, j] - centre)
    length = np.linalg.norm(world[0, FLIP[j]] - world[0, FLIP[k]])  # the length the mirror gives
    along = (start - centre) @ ray
    half = np.sqrt(length**2 - (np.sum((start - centre) ** 2) - along**2))
    places = [centre + (along + s * half) * ray for s in (-1.0, 1.0)]
    return hidden, max(places, key=lambda x: np.linalg.norm(x - world[0, j]))


def test_a_knee_one_view_sees_takes_the_place_along_its_ray_that_the_placed_ankle_allows():
    # One view sees the knee: on its ray two places give the thigh its length from the placed hip. ARN's knee sits
    # at the other one (its leg a neighbour's), which would make the shin to the ankle the views place too long.
    cameras = ring_cameras()
    world = standing_people([(0.0, 0.0)])
    j = J["l_knee"]
    hidden, other = _seen_once_at_the_other_place(cameras, world, "l_knee", "l_hip", 2)
    assert np.linalg.norm(other - world[0, j]) > 200.0
    assert np.linalg.norm(other - world[0, J["l_ankle"]]) > 600.0  # no plausible shin from there
    arn = world.copy()
    arn[0, j] = other
    out = refine(cameras, arn, np.array([0.9]), exact_detections(cameras, world, hidden))
    assert out.views[0, j] == 1
    assert np.linalg.norm(out.joints[0, j] - world[0, j]) < 10.0


def test_an_ankle_one_view_sees_points_its_shin_the_way_the_other_shin_points():
    # One view sees the ankle: on its ray two places give the shin its length from the placed knee (from a camera
    # above, one below the knee and one towards the camera). ARN's ankle sits at the wrong one (its leg a
    # neighbour's); the other shin, which the views place, points the way of the right one.
    cameras = ring_cameras()
    world = standing_people([(0.0, 0.0)])
    j, knee = J["l_ankle"], world[0, J["l_knee"]]
    hidden, other = _seen_once_at_the_other_place(cameras, world, "l_ankle", "l_knee", 0)
    mirror = world[0, J["r_ankle"]] - world[0, J["r_knee"]]
    assert np.linalg.norm(other - world[0, j]) > 200.0
    assert (other - knee) @ mirror < 0.9 * np.linalg.norm(other - knee) * np.linalg.norm(mirror)
    arn = world.copy()
    arn[0, j] = other
    out = refine(cameras, arn, np.array([0.9]), exact_detections(cameras, world, hidden))
    assert out.views[0, j] == 1
    assert np.linalg.norm(out.joints[0, j] - world[0, j]) < 10.0


def test_legs_most_views_swap_below_the_hips_are_uncrossed():
    # Three of five views (people seen from behind) report the knees and ankles left for right, the hips as they
    # are: the views agree on crossed legs, which no body has; their labels are exchanged back.
    cameras = ring_cameras()
    world = standing_people([(0.0, 0.0)])
    views = exact_detections(cameras, world)
    views[:3] = [FrameDetections(people=swap_sides(v.people, ("knee", "ankle"))) for v in views[:3]]
    out = refine(cameras, world + 20.0, np.array([0.9]), views)
    assert np.linalg.norm(out.joints[0] - world[0], axis=-1).max() < 5.0


def test_a_person_most_views_see_from_behind_is_turned_back_by_the_views_that_see_the_face():
    # A detector swaps left and right on a person seen from behind, where the nose is hidden. From ungrouped
    # candidates, three such views of five outvote the two that saw the face on every joint, and the pose came out
    # mirrored whole: each joint at the other side's, 200-800 mm off (Shelf close groups, ungrouped).
    cameras = ring_cameras()
    world = standing_people([(0.0, 0.0)])
    neck, nose = world[0, J["neck"]], world[0, J["nose"]]
    forward = (nose - neck) * np.array([1.0, 1.0, 0.0])
    facing = np.array([(c.center - neck) @ forward / np.linalg.norm(c.center - neck) for c in cameras])
    behind = np.argsort(-facing)[2:]  # all but the two views nearest the face
    hidden = np.zeros((5, 1, NUM_JOINTS), bool)
    hidden[behind, 0, J["nose"]] = True
    views = exact_detections(cameras, world, hidden)
    for v in behind:
        views[v] = FrameDetections(
            people=swap_sides(views[v].people, ("shoulder", "elbow", "wrist", "hip", "knee", "ankle"))
        )
    views = [ungrouped(v) for v in views]
    out = refine(cameras, world + 20.0, np.array([0.9]), views)
    err = np.linalg.norm(out.joints[0] - world[0], axis=-1)
    mirrored = np.linalg.norm(out.joints[0] - world[0, list(FLIP)], axis=-1)
    assert np.all(err <= mirrored) and err.max() < 50.0, {JOINTS[j]: round(float(err[j])) for j in range(NUM_JOINTS)}


def test_a_person_under_a_pose_with_the_neighbours_upper_body_is_seeded_from_the_neck():
    # JEN's one root for two people 0.42 m apart sits at person 1's hips, and the tree gave that pose person 0's neck
    # (its upper body on the neighbour, bench groups, ungrouped seed 0). Person 1's hips are hidden in three views,
    # so only their neck, which no pose holds, can seed them; the root under it is within the gap of the kept root.
    cameras = ring_cameras()
    world = standing_people([(-210.0, 0.0), (210.0, 0.0)])
    hidden = np.zeros((5, 2, NUM_JOINTS), bool)
    hidden[:3, 1, [J["l_hip"], J["r_hip"], J["mid_hip"]]] = True
    views = [ungrouped(v) for v in exact_detections(cameras, world, hidden)]
    upper = [J[n] for n in ("neck", "nose", "l_shoulder", "r_shoulder", "l_elbow", "r_elbow", "l_wrist", "r_wrist")]
    straddling = world[1:].copy()
    straddling[0, upper] = world[0, upper]
    up = np.array([0.0, 0.0, 1.0])
    cfg = RefineConfig()
    under = world[1, J["neck"]] - NECK_ABOVE_ROOT_MM * up
    assert np.linalg.norm(under - straddling[0, J["mid_hip"]]) < cfg.recover_gap_mm
    rig = ViewArrays.of(cameras)
    seeds = _seeds(rig, views, straddling, None, cfg, {}, up)[0]
    assert np.linalg.norm(seeds - world[1, J["mid_hip"]], axis=-1).min() < 200.0
    # The pose with person 1's own neck: nothing seeds person 1 again.
    seeds = _seeds(rig, views, world[1:], None, cfg, {}, up)[0]
    assert len(seeds) == 0 or np.linalg.norm(seeds - world[1, J["mid_hip"]], axis=-1).min() > cfg.recover_gap_mm


def test_a_left_knee_the_views_tie_on_is_not_left_on_the_right_one():
    # Views 0 and 2 report the legs left for right and views 1 and 3 do not see the left leg: at the right knee
    # two views say left and three right, at the left knee two say right; ARN put the left leg on the right one.
    cameras = ring_cameras()
    world = standing_people([(0.0, 0.0)])
    hidden = np.zeros((5, 1, NUM_JOINTS), bool)
    hidden[[1, 3], 0, J["l_knee"]] = hidden[[1, 3], 0, J["l_ankle"]] = True
    views = exact_detections(cameras, world, hidden)
    for v in (0, 2):
        views[v] = FrameDetections(people=swap_sides(views[v].people, ("knee", "ankle")))
    arn = world + 15.0
    arn[0, [J["l_knee"], J["l_ankle"]]] = world[0, [J["r_knee"], J["r_ankle"]]] + 20.0
    out = refine(cameras, arn, np.array([0.9]), [ungrouped(v) for v in views])
    knees = out.joints[0, [J["l_knee"], J["r_knee"]]]
    assert np.linalg.norm(knees[0] - knees[1]) > 100.0
    assert np.linalg.norm(knees - world[0, [J["l_knee"], J["r_knee"]]], axis=-1).max() < 60.0

"""Left and right across views (sides.py): views made to agree by geometry, poses turned against themselves."""

from functools import partial

import numpy as np

from voxeltrack.camera import project_views
from voxeltrack.io.detections import FrameDetections
from voxeltrack.refine import refine
from voxeltrack.sides import consistent_sides, facing_order, front_against, legs_apart, uncrossed_order
from voxeltrack.skeleton import NUM_JOINTS, J
from voxeltrack.training.synthetic import sample_poses
from voxeltrack.triangulation import ViewArrays

from .refine_scenes import ring_cameras, swap_sides


def _person(seed: int = 0) -> np.ndarray:
    """A walking person (J, 3) world mm, feet about z = 0, legs apart."""
    return sample_poses(np.random.default_rng(seed), 1, activities={"walking": 1.0})[0]


def _seen(cameras, pose):
    """Exact 2D people (V, J, 3) of one pose in every view."""
    pixels = project_views(cameras, pose)[0]
    return np.concatenate([pixels, np.ones((len(cameras), NUM_JOINTS, 1))], axis=-1)


def test_views_that_swapped_a_limb_are_made_to_agree_with_the_others():
    cameras = ring_cameras()
    persons = _seen(cameras, _person())
    wrong = persons.copy()
    wrong[1] = swap_sides(persons[1], ("hip", "knee", "ankle"))  # the whole leg
    wrong[3] = swap_sides(persons[3], ("elbow", "wrist"))  # a forearm alone
    view = np.arange(len(cameras))
    out, settled = consistent_sides(ViewArrays.of(cameras), wrong, view, np.zeros(len(cameras), int), 0.1)
    assert np.allclose(out, persons)
    assert settled.all()
    # Two views alone cannot say which of them is wrong: nothing is settled, nothing changes.
    out, settled = consistent_sides(ViewArrays.of(cameras[:2]), wrong[:2], view[:2], np.zeros(2, int), 0.1)
    assert np.allclose(out, wrong[:2]) and not settled.any()


def test_the_labels_most_views_report_are_kept():
    # Three views of five report the legs one way: the pose's labels are theirs, the other two are relabelled.
    cameras = ring_cameras()
    persons = _seen(cameras, _person())
    reported = persons.copy()
    reported[[0, 2]] = swap_sides(persons[[0, 2]], ("hip", "knee", "ankle"))
    out, _ = consistent_sides(ViewArrays.of(cameras), reported, np.arange(5), np.zeros(5, int), 0.1)
    assert np.allclose(out, persons)


def test_a_pose_whose_arn_legs_are_crossed_follows_views_that_disagree_with_it():
    # ARN crossed the shins and two views' detectors swapped the whole leg: each 2D person alone, compared with
    # the crossed pose, would be 'put back' to agree with it; the views compared with each other are not.
    cameras = ring_cameras()
    world = _person()[None]
    views = _seen(cameras, world[0])
    views[[1, 4]] = swap_sides(views[[1, 4]], ("hip", "knee", "ankle"))
    arn = swap_sides(world, ("knee", "ankle")) + 20.0
    out = refine(cameras, arn, np.array([0.9]), [FrameDetections(people=v[None]) for v in views])
    assert np.linalg.norm(out.joints[0] - world[0], axis=-1).max() < 5.0


def test_a_pose_turned_against_itself_gets_its_hips_and_legs_back():
    pose = _person()
    seen = np.full((1, NUM_JOINTS), 3)
    against = np.ones((1, 2), bool)  # a front view reported both pairs the other way round
    assert (facing_order(pose[None], seen, against) == np.arange(NUM_JOINTS)).all()
    turned = swap_sides(pose, ("hip", "knee", "ankle"))
    order = facing_order(turned[None], seen, against)
    assert np.allclose(turned[order[0]], pose)
    # Arms the wrong way round are the arms'.
    arms = swap_sides(pose, ("shoulder", "elbow", "wrist"))
    assert np.allclose(arms[facing_order(arms[None], seen, against)[0]], pose)
    # A person mirrored whole (most views saw them from behind) is turned back whole.
    mirrored = swap_sides(pose, ("shoulder", "elbow", "wrist", "hip", "knee", "ankle"))
    assert np.allclose(mirrored[facing_order(mirrored[None], seen, against)[0]], pose)
    # Left as it is: a pose without a usable nose, or with a hip only one view placed (it may be misplaced).
    blind = turned.copy()
    blind[J["nose"]] = blind[J["neck"]] + 10.0 * (blind[J["neck"]] - blind[J["mid_hip"]]) / 500.0
    assert (facing_order(blind[None], seen, against) == np.arange(NUM_JOINTS)).all()
    weak = seen.copy()
    weak[0, J["r_hip"]] = 1
    assert (facing_order(turned[None], weak, against) == np.arange(NUM_JOINTS)).all()
    # A twisted pose needs no front view; a person mirrored whole does.
    assert np.allclose(turned[facing_order(turned[None], seen, ~against)[0]], pose)
    assert (facing_order(mirrored[None], seen, ~against) == np.arange(NUM_JOINTS)).all()


def test_a_person_mirrored_whole_is_turned_only_where_a_front_view_says_so():
    # Four views saw the person from behind and swapped left and right (their nose weak), and the pose followed
    # them; the fifth saw the face. The 3D nose says the pose is turned either way: the face's view decides.
    cameras = ring_cameras()
    rig = ViewArrays.of(cameras)
    pose = _person()
    mirrored = swap_sides(pose, ("shoulder", "elbow", "wrist", "hip", "knee", "ankle"))
    seen = np.full((1, NUM_JOINTS), 5)
    pixels, depth, _ = project_views(cameras, pose)
    shoulders = np.linalg.norm(pixels[:, J["l_shoulder"]] - pixels[:, J["r_shoulder"]], axis=-1)
    face = int(np.argmax(np.where(depth[:, J["nose"]] < depth[:, J["neck"]], shoulders, -np.inf)))
    behind = _seen(cameras, mirrored)
    behind[:, J["nose"], 2] = 0.2
    owner = [np.zeros(1, int)] * len(cameras)

    def order(people):
        against = front_against(rig, mirrored[None], [v[None] for v in people], owner, 0.1)
        return facing_order(mirrored[None], seen, against)[0]

    people = behind.copy()
    people[face] = _seen(cameras, pose)[face]  # as a detector labels a face: right
    assert np.allclose(mirrored[order(people)], pose)
    # Asked lazily (the refinement's way), and only about the poses it could turn: the same answer.
    ask = partial(front_against, rig, mirrored[None], [v[None] for v in people], owner, 0.1)
    assert np.allclose(mirrored[facing_order(mirrored[None], seen, ask)[0]], pose)
    assert not ask(np.zeros(1, bool)).any()
    # ... though another view with its nose scored (seen side-on from behind) agrees with the pose.
    people[(face + 2) % len(cameras), J["nose"], 2] = 1.0
    assert np.allclose(mirrored[order(people)], pose)
    # The face's view labelled as the pose is: left as it is, though the 3D nose says turn.
    people[face] = _seen(cameras, mirrored)[face]
    assert (order(people) == np.arange(NUM_JOINTS)).all()
    # Views whose nose is weak say nothing, whichever way they label the person.
    assert (order(behind) == np.arange(NUM_JOINTS)).all()


def test_crossed_knees_and_ankles_are_exchanged_and_a_body_with_one_crossed_is_not():
    pose = sample_poses(np.random.default_rng(0), 1, activities={"standing": 1.0})[0]
    seen = np.full((1, NUM_JOINTS), 3)
    knees, ankles = [J["l_knee"], J["r_knee"]], [J["l_ankle"], J["r_ankle"]]
    crossed = pose.copy()
    crossed[knees + ankles] = pose[knees[::-1] + ankles[::-1]]
    assert np.array_equal(uncrossed_order(pose[None], seen)[0], np.arange(NUM_JOINTS))
    assert np.allclose(np.take_along_axis(crossed, uncrossed_order(crossed[None], seen)[0][:, None], 0), pose)
    ankles_only = pose.copy()
    ankles_only[ankles] = pose[ankles[::-1]]
    assert np.array_equal(uncrossed_order(ankles_only[None], seen)[0], np.arange(NUM_JOINTS))
    # A leg joint one view places may be a neighbour's: left as it is.
    once = seen.copy()
    once[0, J["r_ankle"]] = 1
    assert np.array_equal(uncrossed_order(crossed[None], once)[0], np.arange(NUM_JOINTS))


def test_hips_left_for_right_against_legs_and_shoulders_are_the_ones_exchanged():
    pose = sample_poses(np.random.default_rng(0), 1, activities={"standing": 1.0})[0]
    hips = [J["l_hip"], J["r_hip"]]
    swapped = pose.copy()
    swapped[hips] = pose[hips[::-1]]
    order = uncrossed_order(swapped[None], np.full((1, NUM_JOINTS), 3))[0]
    assert np.allclose(np.take_along_axis(swapped, order[:, None], 0), pose)


def test_a_left_knee_and_ankle_on_the_right_ones_hang_from_the_left_hip_by_the_right_leg():
    pose = sample_poses(np.random.default_rng(0), 1, activities={"standing": 1.0})[0]
    seen = np.full((1, NUM_JOINTS), 3)
    left, right = [J["l_knee"], J["l_ankle"]], [J["r_knee"], J["r_ankle"]]
    on_right = pose.copy()
    on_right[left] = pose[right] + 10.0
    out, views = legs_apart(on_right[None], seen)
    assert np.allclose(out[0, right], pose[right]) and (views[0, right] == 3).all()
    assert np.linalg.norm(out[0, left] - pose[left], axis=-1).max() < 100.0  # the two legs' asymmetry
    assert (views[0, left] == 0).all()
    # Poses as bodies are, walking and standing, come back as they were.
    poses = sample_poses(np.random.default_rng(1), 200, activities={"walking": 1.0, "standing": 1.0})
    out, views = legs_apart(poses, np.full(poses.shape[:2], 3))
    assert np.array_equal(out, poses) and (views == 3).all()

import numpy as np
import pytest

from voxeltrack.continuity import Continuity, ContinuityConfig
from voxeltrack.skeleton import NUM_JOINTS, ROOT, J
from voxeltrack.training.synthetic import sample_poses

WRIST = J["l_wrist"]


def _body(x_mm: float = 0.0) -> np.ndarray:
    pose = sample_poses(np.random.default_rng(0), 1, activities="standing")[0]
    return pose + np.array([x_mm, 0.0, 0.0])


def _support(value: int) -> np.ndarray:
    return np.full((1, NUM_JOINTS), value)


def test_a_weak_joint_that_jumps_onto_a_neighbour_is_held_where_the_body_took_it():
    stage = Continuity(ContinuityConfig(), frame_rate=25.0)
    first = _body()
    stage.update(0, np.array([1]), first[None], _support(4))
    walked = first + np.array([30.0, 0.0, 0.0])  # the body moved 30 mm
    seen = walked.copy()
    seen[WRIST] += np.array([0.0, 450.0, 0.0])  # two views put the wrist on the neighbour's
    support = _support(4)
    support[0, WRIST] = 2
    out = stage.update(1, np.array([1]), seen[None], support)
    assert out.held[0, WRIST] and out.held[0].sum() == 1
    np.testing.assert_allclose(out.joints[0, WRIST], walked[WRIST], atol=1e-6)
    np.testing.assert_allclose(np.delete(out.joints[0], WRIST, axis=0), np.delete(seen, WRIST, axis=0))
    assert out.support[0, WRIST] == 4  # the track's, so the next frame may hold it again


def test_a_strongly_seen_joint_moves_freely_however_fast():
    stage = Continuity(ContinuityConfig(), frame_rate=25.0)
    first = _body()
    stage.update(0, np.array([1]), first[None], _support(4))
    swung = first.copy()
    swung[WRIST] += np.array([0.0, 0.0, 400.0])
    out = stage.update(1, np.array([1]), swung[None], _support(3))
    assert not out.held.any() and not out.snapped.any()
    np.testing.assert_array_equal(out.joints[0], swung)


def test_a_weak_jumped_joint_snaps_to_the_candidate_joint_near_its_prediction_unless_another_pose_holds_it():
    first = np.stack([_body(), _body(1500.0)])
    seen = first.copy()
    seen[0, WRIST] = first[1, WRIST] + 20.0  # pose 0's wrist went to pose 1's
    own, theirs = first[0, WRIST] + 15.0, first[1, WRIST]
    strong = np.full((2, NUM_JOINTS), 4)
    weak = strong.copy()
    weak[0, WRIST] = 2

    def second_frame(points, support):
        stage = Continuity(ContinuityConfig(), frame_rate=25.0)
        stage.update(0, np.array([1, 2]), first, strong)
        return stage.update(1, np.array([1, 2]), seen, support, {WRIST: points})

    out = second_frame(np.stack([own, theirs]), weak)
    assert out.snapped[0, WRIST] and out.snapped.sum() == 1 and not out.held.any()
    np.testing.assert_allclose(out.joints[0, WRIST], own)
    out = second_frame(theirs[None], weak)  # only the neighbour's is left: held, not snapped
    assert not out.snapped.any() and out.held[0, WRIST]
    out = second_frame(np.stack([own, theirs]), strong)  # seen by four views: it moved
    assert not out.snapped.any() and not out.held.any()
    np.testing.assert_array_equal(out.joints, seen)


def test_poses_given_as_others_claim_candidates_too():
    # A frame's pose given an id later passes the stage alone (``serial.track_frame``); the frame's other
    # tracked poses still claim the candidates their joints sit on.
    body, seen = _body(), _body()
    seen[WRIST] += np.array([0.0, 450.0, 0.0])
    weak = _support(4)
    weak[0, WRIST] = 2
    candidate = body[WRIST] + 15.0
    neighbour = _body(1500.0)
    neighbour[WRIST] = candidate
    for others, snapped in ((None, True), (neighbour[None], False)):
        stage = Continuity(ContinuityConfig(), frame_rate=25.0)
        stage.update(0, np.array([1]), body[None], _support(4))
        out = stage.update(1, np.array([1]), seen[None], weak, {WRIST: candidate[None]}, others=others)
        assert out.snapped[0, WRIST] == snapped and out.held[0, WRIST] != snapped


def test_a_joint_is_held_at_most_max_hold_frames_in_a_row():
    stage = Continuity(ContinuityConfig(max_hold=3), frame_rate=25.0)
    body = _body()
    stage.update(0, np.array([1]), body[None], _support(4))
    moved = body.copy()
    moved[WRIST] += np.array([0.0, 0.0, 500.0])  # it stays up there, seen weakly
    support = _support(4)
    support[0, WRIST] = 2
    held = [stage.update(t, np.array([1]), moved[None], support).held[0, WRIST] for t in range(1, 6)]
    assert held == [True, True, True, False, False]


def test_the_hips_moved_move_the_root_and_a_lost_track_starts_afresh():
    stage = Continuity(ContinuityConfig(max_gap=2), frame_rate=25.0)
    body = _body()
    stage.update(0, np.array([7]), body[None], _support(4))
    seen = body.copy()
    seen[J["l_hip"]] += np.array([0.0, 300.0, 0.0])
    support = _support(4)
    support[0, J["l_hip"]] = 1
    out = stage.update(1, np.array([7]), seen[None], support)
    assert out.held[0, J["l_hip"]]
    np.testing.assert_allclose(out.joints[0, ROOT], 0.5 * (out.joints[0, J["l_hip"]] + out.joints[0, J["r_hip"]]))
    # Unseen for three frames: nothing to hold it to.
    assert not stage.update(5, np.array([7]), seen[None], support).held.any()


def test_the_speed_limit_follows_the_frame_rate_and_bad_settings_are_refused():
    body = _body()
    seen = body.copy()
    seen[WRIST] += np.array([0.0, 80.0, 0.0])  # 80 mm in a frame: too fast at 60 fps, not at 25
    support = _support(4)
    support[0, WRIST] = 2
    for fps, held in ((25.0, False), (60.0, True)):
        stage = Continuity(ContinuityConfig(), frame_rate=fps)
        stage.update(0, np.array([1]), body[None], _support(4))
        assert stage.update(1, np.array([1]), seen[None], support).held[0, WRIST] == held
    with pytest.raises(ValueError, match="max_hold"):
        ContinuityConfig(max_hold=-1)
    with pytest.raises(ValueError, match="frame_rate"):
        Continuity(frame_rate=0.0)


def test_a_prediction_that_would_break_a_bone_the_reading_keeps_whole_is_not_taken():
    stage = Continuity(ContinuityConfig(), frame_rate=25.0)
    body = _body()
    stage.update(0, np.array([1]), body[None], _support(4))
    turned = body.copy()
    # The forearm swung up fast, seen weakly: its wrist jumped, but the elbow (strong) moved with it, so the
    # wrist's prediction would stretch the forearm past any human one.
    lift = np.array([0.0, 0.0, 600.0])
    turned[J["l_elbow"]] += lift
    turned[WRIST] += lift
    support = _support(4)
    support[0, WRIST] = 2
    out = stage.update(1, np.array([1]), turned[None], support)
    assert not out.held.any() and not out.snapped.any()
    np.testing.assert_array_equal(out.joints[0], turned)


def test_a_weak_joint_is_not_held_while_the_strongly_seen_joints_leave_the_prediction_too():
    # Frames far apart in time (a capture sampled sparsely, its frame rate still the camera's): every limb moved
    # from where the body's motion predicts it, the strongly seen ones included, so the weak wrist's 200 mm
    # is the person moving, not a neighbour's wrist. With the strong joints on their predictions it is held.
    rng = np.random.default_rng(5)
    body = _body()
    support = _support(4)
    support[0, WRIST] = 2
    for spread, articulation, held in ((120.0, 3.0, False), (120.0, 0.0, True), (5.0, 3.0, True)):
        stage = Continuity(ContinuityConfig(articulation=articulation), frame_rate=25.0)
        stage.update(0, np.array([1]), body[None], _support(4))
        moved = body + rng.normal(0.0, spread, body.shape)  # each joint its own way (the limbs turning)
        moved[WRIST] = body[WRIST] + np.array([0.0, 200.0, 0.0])
        out = stage.update(1, np.array([1]), moved[None], support)
        assert out.held[0, WRIST] == held  # articulation 0: the speed limit alone, as before

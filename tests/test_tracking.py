"""Tracking: costs, the gate, the track life cycle, appearance updates, and what Links records."""

from __future__ import annotations

import json

import numpy as np
import pytest

from voxeltrack.occlusion import Occlusion
from voxeltrack.poses import Poses3D
from voxeltrack.tracking import Tracker, TrackerConfig, backfill_ids, track_sequence
from voxeltrack.training.sequences import template_pose


def _poses(*xy: tuple[float, float]) -> Poses3D:
    joints = np.stack([template_pose() + np.array([x, y, 0.0]) for x, y in xy]).reshape(-1, 15, 3)
    return Poses3D(joints=joints, scores=np.ones(len(xy)))


def _unit(*values: float) -> np.ndarray:
    v = np.array(values, dtype=np.float64)
    return v / np.linalg.norm(v)


def test_separated_walkers_keep_their_ids():
    frames = [_poses((100.0 * t, 0.0), (0.0, 2000.0 - 80.0 * t), (-3000.0, 50.0 * t)) for t in range(20)]
    links = track_sequence(frames)
    assert links[0].created == (1, 2, 3)
    for link in links:
        assert link.ids.tolist() == [1, 2, 3]
    assert all(len(link.matched) == 3 and not link.created for link in links[1:])


def test_a_sequence_records_a_confirmed_tracks_first_frame_and_no_one_frame_track():
    # B walks in at frame 2; a ghost lives in frame 3 only.
    frames = [_poses((0.0, 0.0), *[(3000.0, 0.0)] * (t >= 2), *[(-3000.0, 0.0)] * (t == 3)) for t in range(5)]
    ids = [links.ids.tolist() for links in track_sequence(frames)]
    assert ids == [[1], [1], [1, 2], [1, 2, -1], [1, 2]]


def test_gate_rejects_a_jump_and_starts_a_new_track():
    tracker = Tracker(TrackerConfig(gate_mm=500.0, confirm_frames=1))
    tracker.update(0, _poses((0.0, 0.0)))
    links = tracker.update(1, _poses((900.0, 0.0)))
    assert links.rejected == ((1, 0),) and links.created == (2,)
    assert links.ids.tolist() == [2]
    assert not links.gate[0, 0] and links.location_distance[0, 0] == pytest.approx(900.0)


def test_a_few_wild_joints_do_not_push_a_staying_person_past_the_gate():
    tracker = Tracker(TrackerConfig(gate_mm=500.0))
    tracker.update(0, _poses((0.0, 0.0)))
    wild = _poses((20.0, 0.0))
    wild.joints[0, 10:] += np.array([1500.0, 0.0, 0.0])  # a faint person's leg on another blob, 1.5 m away
    links = tracker.update(1, wild)
    # Uncapped, the mean would be (10 x 20 + 5 x 1520) / 15 = 520 mm, past the gate; capped at 1 m it is 347.
    assert links.ids.tolist() == [1] and not links.created
    assert links.location_distance[0, 0] == pytest.approx((10 * 20.0 + 5 * 1000.0) / 15)
    # A whole pose that far away is still a jump.
    assert tracker.update(2, _poses((1520.0, 0.0))).created == (2,)


def test_a_revised_pose_is_what_the_next_frame_is_compared_with():
    tracker = Tracker(TrackerConfig(gate_mm=500.0))
    tracker.update(0, _poses((0.0, 0.0), (3000.0, 0.0)))
    tracker.revise(np.array([2]), _poses((3200.0, 0.0)).joints)  # a later stage moved track 2's pose
    links = tracker.update(1, _poses((0.0, 0.0), (3200.0, 0.0)))
    assert links.ids.tolist() == [1, 2]
    np.testing.assert_allclose(links.location_distance.diagonal(), [0.0, 0.0], atol=1e-9)


def test_gate_grows_with_the_frames_a_track_went_unseen():
    tracker = Tracker(TrackerConfig(gate_mm=500.0, gate_growth_mm=100.0))
    tracker.update(0, _poses((0.0, 0.0)))
    links = tracker.update(5, _poses((800.0, 0.0)))  # unseen for 4 frames: gate 500 + 4 * 100
    assert links.gate_mm.tolist() == [900.0]
    assert links.ids.tolist() == [1]


def test_track_retired_after_max_missed_and_ids_never_reused():
    tracker = Tracker(TrackerConfig(max_missed=3, confirm_frames=1))
    tracker.update(0, _poses((0.0, 0.0)))
    for frame in (1, 2, 3):
        assert tracker.update(frame, Poses3D.empty()).retired == ()
    assert tracker.update(4, Poses3D.empty()).retired == (1,)
    links = tracker.update(5, _poses((0.0, 0.0)))
    assert links.track_ids.tolist() == [] and links.ids.tolist() == [2]


def test_track_missed_for_max_missed_frames_can_still_be_matched():
    tracker = Tracker(TrackerConfig(max_missed=3))
    tracker.update(0, _poses((0.0, 0.0)))
    links = tracker.update(4, _poses((50.0, 0.0)))  # unmatched in frames 1-3: exactly max_missed
    assert links.ids.tolist() == [1]


def test_location_cost_is_distance_over_gate_or_over_the_tracks_farthest_pose():
    by_gate, by_max = Tracker(TrackerConfig(gate_mm=500.0)), Tracker(TrackerConfig(location_norm="max"))
    for tracker in (by_gate, by_max):
        tracker.update(0, _poses((0.0, 0.0), (3000.0, 0.0)))
    links = by_gate.update(1, _poses((100.0, 0.0), (3100.0, 0.0)))
    np.testing.assert_allclose(links.location_cost, np.minimum(links.location_distance / 500.0, 1.0))
    links = by_max.update(1, _poses((100.0, 0.0), (3100.0, 0.0)))
    np.testing.assert_allclose(links.location_cost.max(axis=1), 1.0)
    np.testing.assert_allclose(links.location_cost, links.location_distance / links.location_distance.max(1)[:, None])
    with pytest.raises(ValueError, match="valid: gate, max"):
        TrackerConfig(location_norm="softmax")


def test_appearance_decides_between_equally_near_poses():
    a, b = _unit(1, 0, 0, 0), _unit(0, 1, 0, 0)
    tracker = Tracker(TrackerConfig(gate_mm=800.0))
    tracker.update(0, _poses((0.0, -200.0), (0.0, 200.0)), np.stack([a, b]))
    # Both next poses are equidistant from both tracks; their features say who is who.
    links = tracker.update(1, _poses((300.0, 0.0), (-300.0, 0.0)), np.stack([b, a]))
    assert links.ids.tolist() == [2, 1]
    assert links.appearance_cost[0, 1] == pytest.approx(0.0, abs=1e-6)
    location_only = Tracker(TrackerConfig(use_appearance=False, gate_mm=800.0))
    location_only.update(0, _poses((0.0, -200.0), (0.0, 200.0)))
    assert location_only.update(1, _poses((300.0, 0.0), (-300.0, 0.0))).appearance_cost is None


def test_matched_track_feature_is_blended_with_momentum():
    a, b = _unit(1, 0, 0), _unit(0, 1, 0)
    tracker = Tracker(TrackerConfig(momentum=0.9))
    tracker.update(0, _poses((0.0, 0.0)), a[None])
    tracker.update(1, _poses((10.0, 0.0)), b[None])
    expected = 0.9 * a + 0.1 * b
    np.testing.assert_allclose(tracker.active[0].feature, expected / np.linalg.norm(expected), atol=1e-6)


def test_pose_without_feature_falls_back_to_location():
    a = _unit(1, 0, 0)
    tracker = Tracker(TrackerConfig(use_location=False))
    tracker.update(0, _poses((0.0, 0.0), (2000.0, 0.0)), np.stack([a, _unit(0, 1, 0)]))
    links = tracker.update(1, _poses((2050.0, 0.0), (20.0, 0.0)), np.stack([np.zeros(3), a]))
    assert np.isnan(links.appearance_cost[:, 0]).all()
    assert links.ids.tolist() == [2, 1]


def test_occlusion_weights_pick_the_views_fused():
    own, other = _unit(1, 0, 0), _unit(0, 1, 0)
    view_features = np.stack([own, other, other])[None]  # (1, 3, 3): two views show someone else
    occ = Occlusion(
        weights=np.array([[1.0, 0.0, 0.0]]), visible_fraction=np.array([[1.0, 0.2, 0.1]]),
        boxes=np.zeros((1, 3, 4)), depth=np.ones((1, 3)), image_sizes=((8, 8),) * 3, scale=1.0,
    )  # fmt: skip
    with_mask = Tracker(TrackerConfig(use_occlusion=True))
    with_mask.update(0, _poses((0.0, 0.0)), view_features=view_features, occlusion=occ)
    np.testing.assert_allclose(with_mask.active[0].feature, own, atol=1e-6)
    without = Tracker(TrackerConfig(use_occlusion=False))
    links = without.update(0, _poses((0.0, 0.0)), view_features=view_features, occlusion=occ)
    assert without.active[0].feature @ other > without.active[0].feature @ own
    assert links.view_weights.tolist() == [[1.0, 1.0, 1.0]]


def test_links_to_json_is_strict_json():
    tracker = Tracker()
    tracker.update(0, _poses((0.0, 0.0)), np.array([[1.0, 0.0]]))
    links = tracker.update(1, _poses((30.0, 0.0), (4000.0, 0.0)), np.array([[1.0, 0.0], [0.0, 0.0]]))
    doc = json.loads(json.dumps(links.to_json(), allow_nan=False))
    assert doc["ids"] == [1, -1] and doc["matched"] == [[1, 0]] and doc["created"] == doc["tentative"] == [2]
    assert doc["appearance_cost"][0][1] is None and doc["has_feature"] == [True, False]


def test_frames_must_increase_and_config_needs_a_cue():
    tracker = Tracker()
    tracker.update(3, _poses((0.0, 0.0)))
    with pytest.raises(ValueError, match="frames must increase"):
        tracker.update(3, _poses((0.0, 0.0)))
    with pytest.raises(ValueError, match="at least one cue"):
        TrackerConfig(use_appearance=False, use_location=False)


def test_weak_poses_only_continue_tracks_and_strong_ones_come_first():
    tracker = Tracker(TrackerConfig(weak_streak=5))
    for t in range(5):
        tracker.update(t, _poses((0.0, 0.0), (3000.0, 0.0)))
    # Frame 5: track 1's person fades (weak, nearby); a weak ghost far from everyone; track 2's person both as a
    # strong pose and as a weak double a little nearer to its last position.
    poses = _poses((60.0, 0.0), (-4000.0, 0.0), (3100.0, 0.0), (3010.0, 0.0))
    links = tracker.update(5, poses, may_start=np.array([False, False, True, False]))
    assert links.ids.tolist() == [1, -1, 2, -1]  # the ghost starts nothing, the strong pose beats its weak double
    assert links.created == () and set(links.matched) == {(1, 0), (2, 2)}
    kept = links.select(links.ids != -1)
    assert kept.ids.tolist() == [1, 2] and set(kept.matched) == {(1, 0), (2, 1)}
    assert kept.cost.shape == (2, 2) and kept.location_distance[0, 0] == pytest.approx(60.0)
    # A track too young to have a streak, or one that missed the previous frame, takes no weak pose.
    young = Tracker(TrackerConfig(weak_streak=5))
    young.update(0, _poses((0.0, 0.0)))
    assert young.update(1, _poses((50.0, 0.0)), may_start=np.array([False])).ids.tolist() == [-1]
    # A weak pose alone never starts a track.
    fresh = Tracker().update(0, _poses((0.0, 0.0)), may_start=np.array([False]))
    assert fresh.ids.tolist() == [-1] and fresh.created == ()
    with pytest.raises(ValueError, match="may_start"):
        Tracker().update(0, _poses((0.0, 0.0)), may_start=np.array([True, False]))


def test_a_pose_no_track_holds_gets_the_results_stores_no_track_id():
    # The tracker and the results store must agree on "no track": a record made from the tracker's ids keeps
    # exactly the tracked poses. Ids are any integers in tracks.json (CONTRACT.md), 0 included, so -1 it is.
    from voxeltrack.io.results import FrameRecord
    from voxeltrack.tracks import NO_TRACK

    assert NO_TRACK == -1
    links = Tracker().update(0, _poses((0.0, 0.0), (3000.0, 0.0)), may_start=np.array([True, False]))
    assert links.ids.tolist() == [1, NO_TRACK]
    record = FrameRecord(0, _poses((0.0, 0.0), (3000.0, 0.0)), track_ids=links.ids)
    assert record.frame_tracks().ids.tolist() == [1]


def test_a_close_group_keeps_its_ids_through_a_straddling_pose_and_a_missed_neighbour():
    # Two people 420 mm apart (the closest of ``bench groups``). In frame 5 B is missed and a pose beside A
    # straddles the two, 270 mm from A and 580 mm from B (past B's gate). A square assignment paired B's track
    # with A's pose and A's track with the straddler (costs 0.84 + 0.54 against 0 and a forbidden pair).
    a, b = (0.0, 0.0), (420.0, 0.0)
    tracker = Tracker()
    for t in range(5):
        tracker.update(t, _poses(a, b))
    links = tracker.update(5, _poses(a, (-100.0, 250.0)))
    assert links.ids.tolist() == [1, -1]  # A keeps its id; the straddler is only a tentative track
    assert links.tentative == links.created == (3,) and links.matched == ((1, 0),)
    # B comes back: its own track takes it; the straddler's tentative track, unmatched, goes at once.
    links = tracker.update(6, _poses(a, b))
    assert links.ids.tolist() == [1, 2] and links.retired == (3,)
    assert [t.id for t in tracker.active] == [1, 2]


def test_a_track_started_after_the_first_frame_gets_no_id_unless_it_lasts():
    tracker = Tracker(TrackerConfig(confirm_frames=3))
    # Everyone in the first frame is recorded at once, however close.
    assert tracker.update(0, _poses((0.0, 0.0), (2000.0, 0.0), (2450.0, 0.0))).ids.tolist() == [1, 2, 3]
    # A duplicate 300 mm beside person 1 for two frames: never recorded, never an id of its own.
    for t in (1, 2):
        links = tracker.update(t, _poses((0.0, 0.0), (2000.0, 0.0), (2450.0, 0.0), (300.0, 0.0)))
        assert links.ids.tolist() == [1, 2, 3, -1] and links.tentative == links.created
    assert tracker.update(3, _poses((0.0, 0.0), (2000.0, 0.0), (2450.0, 0.0))).ids.tolist() == [1, 2, 3]
    # Someone who walks in and stays gets an id from their third frame on, and that frame names their first two
    # poses for the caller to record under it (``backfill_ids``).
    links = [tracker.update(t, _poses((0.0, 0.0), (2000.0, 0.0), (2450.0, 0.0), (-3000.0, 0.0))) for t in (4, 5, 6, 7)]
    got = [lk.ids[3] for lk in links]
    assert got[:2] == [-1, -1] and got[2] == got[3] > 3
    assert [lk.backfill for lk in links] == [(), (), ((got[2], 4, 3), (got[2], 5, 3)), ()]
    held = {4: links[0].ids, 5: links[1].ids}
    filled = backfill_ids(held, links[2])
    assert list(filled) == [4, 5] and all(ids.tolist() == [1, 2, 3, got[2]] for ids in filled.values())
    assert held[4].tolist() == [1, 2, 3, -1]  # new arrays: the held ones stay as they were
    with pytest.raises(ValueError, match="not held"):
        backfill_ids({5: links[1].ids}, links[2])
    # confirm_frames=1: every new track is recorded at once.
    at_once = Tracker(TrackerConfig(confirm_frames=1))
    at_once.update(0, _poses((0.0, 0.0)))
    assert at_once.update(1, _poses((0.0, 0.0), (300.0, 0.0))).ids.tolist() == [1, 2]
    with pytest.raises(ValueError, match="confirm_frames"):
        TrackerConfig(confirm_frames=0)

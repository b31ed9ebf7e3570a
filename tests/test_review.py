"""The review queue: injected errors of each kind are flagged where they are, with the fix that undoes them;
clean tracks raise no flag; recomputing after an edit gives what a full rebuild gives."""

from __future__ import annotations

import numpy as np
import pytest

from voxeltrack import edits
from voxeltrack.review import ReviewConfig, build_queue, link_risks, space_bounds
from voxeltrack.skeleton import FLIP
from voxeltrack.tracks import FrameTracks

from .review_scenes import GHOST_AT, SWAP_AT, tracks_of, walking, with_errors

BOUNDS = space_bounds(np.zeros(3), np.array([8000.0, 8000.0, 2000.0]))


def test_clean_walk_raises_no_flag():
    joints, scores = walking(people=3)
    assert build_queue(tracks_of(joints, scores), bounds=BOUNDS).flags == ()


def test_swap_is_flagged_at_its_frame_and_its_fix_clears_it():
    tracks = with_errors()
    flags = build_queue(tracks, bounds=BOUNDS).flags
    identity = [f for f in flags if f.kind == "identity"]
    assert [(f.first_frame, f.tracks) for f in identity] == [(SWAP_AT, (1, 2))]
    assert flags[0].kind == "identity"  # the most severe
    fixed = edits.edit_from_json(identity[0].suggestion).apply(tracks)
    assert not [f for f in build_queue(fixed, bounds=BOUNDS).flags if f.kind in ("identity", "anomaly")]


def test_ghost_is_flagged_over_its_frames_with_delete():
    flags = build_queue(with_errors(), bounds=BOUNDS).flags
    (ghost,) = [f for f in flags if f.kind == "ghost"]
    assert (ghost.first_frame, ghost.last_frame, ghost.tracks) == (GHOST_AT, GHOST_AT + 1, (3,))
    assert ghost.suggestion == {"op": "delete", "track_id": 3}


def test_fragment_inside_the_space_suggests_merge_but_not_at_its_edge():
    joints, scores = walking(frames=60)
    ids = np.tile([1, 2], (60, 1))
    ids[40:, 0] = 3
    tracks = tracks_of(joints, scores, ids)
    tracks = edits.delete(tracks, 1, from_frame=30, to_frame=39)
    flags = build_queue(tracks, bounds=BOUNDS).flags
    assert [(f.kind, f.tracks, f.suggestion) for f in flags] == [
        ("fragment", (1, 3), {"op": "merge", "keep_id": 1, "other_id": 3})
    ]
    # The same gap where the floor ends (people step out there) is no fragment.
    near_edge = space_bounds(np.array([0.0, -2500.0, 0.0]), np.array([8000.0, 4500.0, 2000.0]))
    assert not [f for f in build_queue(tracks, bounds=near_edge).flags if f.kind == "fragment"]


@pytest.mark.parametrize("glitch", ["jump", "flip", "bone"])
def test_one_frame_glitch_is_an_anomaly_with_no_automatic_fix(glitch):
    joints, scores = walking()
    if glitch == "jump":
        joints[15, 0] += [500.0, 300.0, 0.0]
    elif glitch == "flip":
        joints[15, 0] = joints[15, 0, list(FLIP)]
    else:
        joints[15, 0, 5] += (joints[15, 0, 5] - joints[15, 0, 4]) * 0.9  # the left forearm nearly doubled
    flags = build_queue(tracks_of(joints, scores), bounds=BOUNDS).flags
    anomalies = [f for f in flags if f.kind == "anomaly"]
    assert anomalies and all(f.tracks == (1,) and f.last_frame >= 15 and f.first_frame <= 16 for f in anomalies)
    assert all(f.suggestion is None for f in anomalies)


def test_duplicate_pose_suggests_deleting_the_weaker_over_its_frames():
    joints, scores = walking(people=1)
    tracks = tracks_of(joints, scores)
    changed = {}
    for t in range(10, 16):
        ft = tracks.frames[t]
        twin = ft.joints[0] + 40.0
        changed[t] = FrameTracks(
            t, np.append(ft.ids, 7), np.append(ft.scores, 0.5), np.concatenate([ft.joints, twin[None]])
        )
    flags = build_queue(tracks.replace_frames(changed), bounds=BOUNDS).flags
    dup = [f for f in flags if f.kind == "duplicate"]
    assert [(f.tracks, f.first_frame, f.last_frame) for f in dup] == [((7, 1), 10, 15)]
    assert dup[0].suggestion == {"op": "delete", "track_id": 7, "from_frame": 10, "to_frame": 15}


@pytest.mark.parametrize(
    "edit",
    [
        edits.Swap(1, 2, from_frame=SWAP_AT),
        edits.Delete(3),
        edits.Swap(1, 2, from_frame=5, to_frame=9),
        edits.Split(1, 30),
    ],
)
def test_update_after_an_edit_equals_a_full_rebuild(edit):
    tracks = with_errors()
    queue = build_queue(tracks, bounds=BOUNDS)
    edited = edit.apply(tracks)
    assert queue.update(edited).flags == build_queue(edited, bounds=BOUNDS).flags


def test_link_where_appearance_preferred_the_swap_is_flagged():
    tracks = with_errors()
    doc = {
        "frame": 30,
        "track_ids": [1, 2],
        "matched": [[1, 0], [2, 1]],
        "appearance_cost": [[0.6, 0.1], [0.1, 0.6]],  # each track looks like the other's pose
        "cost": [[0.35, 0.45], [0.45, 0.35]],
    }
    risks = link_risks([doc, {**doc, "frame": 31, "appearance_cost": [[0.1, 0.6], [0.6, 0.1]]}])
    assert [(r.frame, r.track_a, r.track_b) for r in risks] == [(30, 1, 2)]
    flags = build_queue(tracks, bounds=BOUNDS, links=risks, raw_tracks=tracks).flags
    assert any(f.kind == "identity" and f.first_frame == 30 and f.tracks == (1, 2) for f in flags)


def test_config_refuses_nonsense():
    with pytest.raises(ValueError, match="bone_ratio"):
        ReviewConfig(bone_ratio=0.9)


def test_track_resuming_with_another_build_suggests_a_split():
    joints, scores = walking(people=2, spacing_mm=1500)
    joints[:, 1, :, 2] *= 1.15  # the second person is taller: longer bones
    taller = joints[:, 1].copy()
    joints[25:, 0] = taller[25:]  # track 1 loses its person at frame 20 and takes up the taller one at 25
    tracks = tracks_of(joints[:, :1], scores[:, :1])
    tracks = edits.delete(tracks, 1, from_frame=20, to_frame=24)
    flags = build_queue(tracks, bounds=BOUNDS).flags
    resumed = [f for f in flags if f.kind == "identity"]
    assert [(f.tracks, f.first_frame) for f in resumed] == [((1,), 25)]
    assert resumed[0].suggestion == {"op": "split", "track_id": 1, "at_frame": 25, "new_id": None}
    same = edits.delete(tracks_of(*walking(people=1)), 1, from_frame=20, to_frame=24)  # the same person back
    assert not [f for f in build_queue(same, bounds=BOUNDS).flags if f.kind == "identity"]

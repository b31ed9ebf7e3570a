import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from voxeltrack.edits import (
    MAX_TRACK_ID,
    Delete,
    EditError,
    Merge,
    Relabel,
    Split,
    Swap,
    delete,
    edit_from_json,
    edit_to_json,
    followed_selection,
    merge,
    relabel,
    resolve,
    split,
    swap,
)
from voxeltrack.tracks import FrameTracks, Tracks


def scene(layout: dict[int, list[int]]) -> Tracks:
    """Tracks whose frame f holds the ids ``layout[f]``; each person's joints encode (frame, row) so that
    tests can check that edits move ids only, never poses."""
    frames = []
    for f in sorted(layout):
        ids = layout[f]
        joints = np.zeros((len(ids), 15, 3))
        joints[:, :, 0] = f
        joints[:, :, 1] = np.arange(len(ids))[:, None]
        frames.append(FrameTracks(f, np.array(ids, dtype=np.int64), np.full(len(ids), 0.9), joints))
    return Tracks(tuple(frames))


def ids_by_frame(tracks: Tracks) -> dict[int, list[int]]:
    return {ft.frame: ft.ids.tolist() for ft in tracks}


BASE = {0: [1, 2], 1: [1, 2], 2: [1, 2], 3: [1, 2, 3], 4: [2, 3], 5: []}


def test_a_selection_follows_its_track_through_an_edit():
    tracks, apart = scene(BASE), scene({0: [1], 1: [1], 2: [4], 3: [4]})
    cases = [
        (tracks, Relabel(1, 7), 1, 7),  # relabelled: the new id
        (tracks, Relabel(1, 7, from_frame=2), 1, 7),  # as the page does, also for a part of the track
        (tracks, Relabel(1, 7), 2, 2),  # another track: untouched
        (apart, Merge(4, 1), 1, 4),  # merged into another: the one kept
        (tracks, Delete(3), 3, None),  # gone: nothing selected
        (tracks, Swap(1, 2), 1, 1),
        (tracks, Split(1, 2), None, None),
    ]
    for before_tracks, edit, before, after in cases:
        assert followed_selection(edit, before, edit.apply(before_tracks)) == after, (edit, before)


def test_relabel_changes_the_track_from_a_frame_on():
    out = relabel(scene(BASE), 1, 7, from_frame=2)
    assert ids_by_frame(out) == {0: [1, 2], 1: [1, 2], 2: [7, 2], 3: [7, 2, 3], 4: [2, 3], 5: []}


def test_relabel_to_an_id_present_in_the_same_frame_is_refused_naming_frame_and_ids():
    with pytest.raises(EditError) as info:
        relabel(scene(BASE), 1, 3, from_frame=2)
    message = str(info.value)
    assert "frame 3" in message and "id 3" in message and "1 -> 3" in message and "\n" not in message


def test_relabel_of_an_absent_track_is_refused():
    with pytest.raises(EditError, match="track 9 does not appear"):
        relabel(scene(BASE), 9, 4)


def test_swap_exchanges_ids_only_inside_the_range():
    out = swap(scene(BASE), 1, 2, from_frame=1, to_frame=3)
    assert ids_by_frame(out) == {0: [1, 2], 1: [2, 1], 2: [2, 1], 3: [2, 1, 3], 4: [2, 3], 5: []}


def test_swap_twice_gives_back_the_original():
    base = scene(BASE)
    assert swap(swap(base, 2, 3, from_frame=3), 2, 3, from_frame=3) == base


def test_merge_gives_the_second_track_the_first_id():
    base = scene({0: [1], 1: [1], 2: [4], 3: [4, 2]})
    assert ids_by_frame(merge(base, 1, 4)) == {0: [1], 1: [1], 2: [1], 3: [1, 2]}


def test_merge_of_tracks_that_share_a_frame_is_refused():
    with pytest.raises(EditError, match=r"both tracks appear in frames 0, 1, 2, 3"):
        merge(scene(BASE), 1, 2)


def test_split_gives_later_frames_one_more_than_the_largest_id():
    out = split(scene(BASE), 2, 3)
    assert ids_by_frame(out) == {0: [1, 2], 1: [1, 2], 2: [1, 2], 3: [1, 4, 3], 4: [4, 3], 5: []}


def test_split_with_a_given_id_that_clashes_is_refused():
    with pytest.raises(EditError, match="frame 3"):
        split(scene(BASE), 2, 3, new_id=1)


def test_split_at_the_first_frame_of_a_track_is_refused():
    with pytest.raises(EditError, match="starts at frame 3"):
        split(scene(BASE), 3, 3)


def test_delete_removes_the_track_over_the_range_only():
    out = delete(scene(BASE), 2, from_frame=1, to_frame=3)
    assert ids_by_frame(out) == {0: [1, 2], 1: [1], 2: [1], 3: [1, 3], 4: [2, 3], 5: []}
    assert out.frame(3).joints[:, 0, 1].tolist() == [0, 2]  # the right poses stayed


def test_edits_move_ids_never_poses_and_share_untouched_frames():
    base = scene(BASE)
    out = relabel(base, 3, 8)
    for a, b in zip(base, out, strict=True):
        assert np.array_equal(a.joints, b.joints) and np.array_equal(a.scores, b.scores)
    assert out.frames[0] is base.frames[0]  # frame 0 has no track 3: not copied


def test_edit_records_apply_like_the_functions():
    base = scene(BASE)
    assert Relabel(1, 7, from_frame=2).apply(base) == relabel(base, 1, 7, from_frame=2)
    assert Swap(1, 2, 1, 3).apply(base) == swap(base, 1, 2, from_frame=1, to_frame=3)
    assert Merge(2, 3).apply(scene({0: [2], 1: [3]})) == merge(scene({0: [2], 1: [3]}), 2, 3)
    assert Split(2, 3).apply(base) == split(base, 2, 3)
    assert Delete(2, to_frame=1).apply(base) == delete(base, 2, to_frame=1)


@pytest.mark.parametrize(
    "edit",
    [Relabel(1, 7, 2, None), Swap(1, 2, None, 4), Merge(3, 4), Split(2, 10), Split(2, 10, 9), Delete(5)],
)
def test_edit_json_round_trip(edit):
    doc = json.loads(json.dumps(edit_to_json(edit)))
    assert doc["op"] == edit.op
    assert edit_from_json(doc) == edit


@pytest.mark.parametrize(
    ("doc", "words"),
    [
        ({"op": "rename", "track_id": 1}, "valid ops: relabel, swap, merge, split, delete"),
        ({"op": "relabel", "track_id": 1}, "missing field 'new_id'"),
        ({"op": "relabel", "track_id": 1, "new_id": "2"}, "'new_id' must be an integer"),
        ({"op": "merge", "keep_id": 1, "other_id": 2, "extra": 0}, "unknown field(s) extra"),
        ({"op": "delete", "track_id": 1.5}, "'track_id' must be an integer"),
        ([1, 2], "JSON object"),
    ],
)
def test_edit_from_json_rejects_malformed_edits(doc, words):
    with pytest.raises(EditError) as info:
        edit_from_json(doc)
    assert words in str(info.value)


def test_resolve_fixes_the_new_id_of_a_split():
    base = scene(BASE)
    resolved = resolve(Split(2, 3), base)
    assert resolved == Split(2, 3, new_id=4)
    assert resolved.apply(base) == Split(2, 3).apply(base)


# Random edit sequences: whatever is accepted keeps every pose and never gives one id to two people.
_ids = st.integers(0, 5)
_frame = st.one_of(st.none(), st.integers(0, 6))
_edits = st.one_of(
    st.builds(Relabel, _ids, _ids, _frame, _frame),
    st.builds(Swap, _ids, _ids, _frame, _frame),
    st.builds(Merge, _ids, _ids),
    st.builds(Split, _ids, st.integers(0, 6), st.one_of(st.none(), _ids)),
    st.builds(Delete, _ids, _frame, _frame),
)


@settings(max_examples=60, deadline=None)
@given(st.lists(_edits, max_size=8))
def test_accepted_edits_keep_ids_unique_per_frame_and_poses_unchanged(edits):
    base = scene({0: [0, 1], 1: [0, 1, 2], 2: [1, 2], 3: [2], 4: [], 5: [3, 4], 6: [4, 0]})
    tracks = base
    deleted = 0
    for edit in edits:
        before = sum(len(ft) for ft in tracks)
        try:
            tracks = edit.apply(tracks)
        except EditError:
            continue
        deleted += before - sum(len(ft) for ft in tracks)
        assert isinstance(edit, Delete) or before == sum(len(ft) for ft in tracks)
    for ft in tracks:
        assert np.unique(ft.ids).size == ft.ids.size
    poses = {(ft.frame, int(r)) for ft in tracks for r in ft.joints[:, 0, 1]}
    all_poses = {(ft.frame, r) for ft in base for r in range(len(ft))}
    assert poses <= all_poses and len(all_poses) - len(poses) == deleted


@pytest.mark.parametrize("big", [MAX_TRACK_ID + 1, 2**63, 2**64])
def test_ids_beyond_the_bound_are_refused_not_wrapped(big):
    tracks = scene({0: [1, 2], 1: [1]})
    for edit in (
        lambda: relabel(tracks, 1, big),
        lambda: relabel(tracks, big, 3),
        lambda: swap(tracks, 1, big),
        lambda: split(tracks, 1, 1, new_id=big),
        lambda: delete(tracks, big),
        lambda: delete(tracks, 1, from_frame=-big),
    ):
        with pytest.raises(EditError):
            edit()
    with pytest.raises(EditError, match="between"):
        edit_from_json({"op": "relabel", "track_id": 1, "new_id": big})
    assert relabel(tracks, 1, MAX_TRACK_ID).frame(0).ids.tolist() == [MAX_TRACK_ID, 2]

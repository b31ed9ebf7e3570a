"""review.json: written atomically, read back, statuses that follow the journal, one-line errors."""

from __future__ import annotations

from pathlib import Path

import pytest

from voxeltrack.edits import Swap
from voxeltrack.errors import VoxelTrackError
from voxeltrack.io.journal import HistoryItem
from voxeltrack.io.reviews import ReviewState, read_state, review_log, write_state
from voxeltrack.review import Flag

FLAG = Flag("identity:1-2:20", "identity", 20, 20, (1, 2), 0.9, {"op": "swap", "id_a": 1, "id_b": 2}, "why")
OTHER = Flag("ghost:3:8", "ghost", 8, 9, (3,), 0.8, {"op": "delete", "track_id": 3}, "why")


def test_state_round_trips_and_applied_follows_undo(tmp_path: Path):
    path = tmp_path / "review.json"
    state = ReviewState({}).with_entry(FLAG, "applied", edit_seq=4).with_entry(OTHER, "dismissed")
    write_state(path, state)
    back = read_state(path)
    in_force = [HistoryItem(4, Swap(1, 2), "t", False)]
    undone = [HistoryItem(4, Swap(1, 2), "t", True)]
    assert back.status(FLAG.id, in_force) == "applied" and back.status(FLAG.id, undone) == "open"
    assert back.status(OTHER.id) == "dismissed" and back.status("anomaly:1:3") == "open"
    assert back.without(OTHER.id).status(OTHER.id) == "open"


def test_log_keeps_applied_flags_the_queue_lost(tmp_path: Path):
    state = ReviewState({}).with_entry(FLAG, "applied", edit_seq=0)
    log = review_log([OTHER], state, [HistoryItem(0, Swap(1, 2), "t", False)])
    assert [(f["id"], f["status"]) for f in log["flags"]] == [(OTHER.id, "open"), (FLAG.id, "applied")]
    assert log["counts"] == {"applied": 1, "dismissed": 0, "open": 1}


@pytest.mark.parametrize(
    ("text", "problem"),
    [
        ("{nope", "not valid JSON"),
        ('{"format": "x"}', "format"),
        ('{"format": "voxeltrack.review/1", "flags": {"a": {}}}', "status"),
    ],
)
def test_damaged_state_is_one_line_naming_the_file(tmp_path: Path, text: str, problem: str):
    path = tmp_path / "review.json"
    path.write_text(text)
    with pytest.raises(VoxelTrackError, match=problem) as info:
        read_state(path)
    assert "review.json" in str(info.value) and "\n" not in str(info.value)

import json
import multiprocessing
import os
import random
import signal
import time
from pathlib import Path

import numpy as np
import pytest

from voxeltrack.edits import Delete, Edit, EditError, Merge, Relabel, Split, Swap
from voxeltrack.errors import VoxelTrackError
from voxeltrack.io.journal import JOURNAL_NAME, Journal
from voxeltrack.tracks import FrameTracks, Tracks


def base_tracks() -> Tracks:
    """Frames 0-9; ids 1 and 2 everywhere, id 3 in frames 5-9."""
    frames = []
    for f in range(10):
        ids = [1, 2] + ([3] if f >= 5 else [])
        joints = np.full((len(ids), 15, 3), float(f)) + np.arange(len(ids))[:, None, None]
        frames.append(FrameTracks(f, np.array(ids), np.full(len(ids), 0.8), joints))
    return Tracks(tuple(frames))


def ids(tracks: Tracks) -> list[list[int]]:
    return [ft.ids.tolist() for ft in tracks]


def test_replaying_the_journal_gives_the_same_tracks_as_applying_the_edits(tmp_path: Path):
    base = base_tracks()
    journal = Journal.for_session(tmp_path, base=base)
    edits: list[Edit] = [Swap(1, 2, from_frame=3), Split(3, 7), Delete(1, to_frame=1)]
    for edit in edits:
        live = journal.append(edit)
    expected = base
    resolved: list[Edit] = [Swap(1, 2, from_frame=3), Split(3, 7, new_id=4), Delete(1, to_frame=1)]
    for edit in resolved:
        expected = edit.apply(expected)
    assert live == expected
    assert Journal(tmp_path / JOURNAL_NAME).apply(base) == expected  # a fresh reader, from the file alone
    assert Journal(tmp_path / JOURNAL_NAME).apply(base) == Journal(tmp_path / JOURNAL_NAME).apply(base)


def test_journal_lines_hold_seq_op_edit_and_time(tmp_path: Path):
    journal = Journal(tmp_path / JOURNAL_NAME, base=base_tracks())
    journal.append(Split(3, 7))
    journal.undo()
    journal.redo()
    lines = [json.loads(line) for line in (tmp_path / JOURNAL_NAME).read_text().splitlines()]
    assert [(d["seq"], d["op"]) for d in lines] == [(0, "edit"), (1, "undo"), (2, "redo")]
    assert lines[0]["edit"] == {"op": "split", "track_id": 3, "at_frame": 7, "new_id": 4}  # new id fixed
    assert all(d["edit"] == lines[0]["edit"] for d in lines)
    assert lines[0]["time"].endswith("Z")


def test_undo_and_redo_walk_the_history_and_a_new_edit_clears_redo(tmp_path: Path):
    base = base_tracks()
    journal = Journal(tmp_path / JOURNAL_NAME, base=base)
    a = journal.append(Relabel(3, 9))
    b = journal.append(Swap(1, 2))
    assert journal.undo() == a
    assert journal.undo() == base
    assert not journal.can_undo and journal.can_redo
    with pytest.raises(EditError, match="nothing to undo"):
        journal.undo()
    assert journal.redo() == a
    assert [(h.edit, h.undone) for h in journal.history()] == [(Relabel(3, 9), False), (Swap(1, 2), True)]
    assert journal.redo() == b
    journal.undo()
    journal.append(Delete(2, from_frame=8))  # drops Swap(1, 2) from the redo stack
    assert not journal.can_redo
    assert [h.edit for h in journal.history()] == [Relabel(3, 9), Delete(2, from_frame=8)]
    with pytest.raises(EditError, match="nothing to redo"):
        journal.redo()
    assert Journal(journal.path).apply(base) == journal.current


def test_a_refused_edit_is_never_journaled(tmp_path: Path):
    journal = Journal(tmp_path / JOURNAL_NAME, base=base_tracks())
    journal.append(Swap(1, 2))
    size = journal.path.stat().st_size
    with pytest.raises(EditError, match="frames 5, 6"):
        journal.append(Relabel(1, 3, from_frame=2))  # 3 is present from frame 5
    with pytest.raises(EditError, match="two people"):
        journal.append(Merge(1, 2))
    assert journal.path.stat().st_size == size and len(journal.entries()) == 1


def test_appending_without_base_tracks_is_refused(tmp_path: Path):
    with pytest.raises(ValueError, match="base tracks"):
        Journal(tmp_path / JOURNAL_NAME).append(Swap(1, 2))
    assert not (tmp_path / JOURNAL_NAME).exists()


def test_a_journal_that_no_longer_fits_the_tracks_says_which_line(tmp_path: Path):
    journal = Journal(tmp_path / JOURNAL_NAME, base=base_tracks())
    journal.append(Swap(1, 2))
    journal.append(Relabel(3, 7))
    other = Tracks(tuple(FrameTracks(f, np.array([1, 2]), np.ones(2), np.zeros((2, 15, 3))) for f in range(3)))
    with pytest.raises(VoxelTrackError, match=r"edits.jsonl: line 2 \(relabel track 3 as 7 in all frames\)"):
        Journal(journal.path).apply(other)


def test_a_damaged_line_before_the_end_is_an_error_naming_the_line(tmp_path: Path):
    journal = Journal(tmp_path / JOURNAL_NAME, base=base_tracks())
    journal.append(Swap(1, 2))
    journal.append(Swap(1, 3, from_frame=6))
    lines = journal.path.read_bytes().split(b"\n")
    journal.path.write_bytes(b"\n".join([lines[0][:-5] + b"xxxxx", *lines[1:]]))
    with pytest.raises(VoxelTrackError, match="line 1 is damaged"):
        Journal(journal.path)


def _write_half_a_line_then_wait(path: str) -> None:
    journal = Journal(path, base=base_tracks())
    journal.append(Swap(1, 2))
    journal.append(Relabel(3, 5))
    fd = os.open(path, os.O_WRONLY | os.O_APPEND)
    os.write(fd, b'{"seq":2,"op":"edit","edit":{"op":"swap","id_a":1,')  # crash in the middle of a line
    os.fsync(fd)
    time.sleep(60)


def _append_forever(path: str) -> None:
    journal = Journal(path, base=base_tracks())
    while True:
        n = len(journal.entries())
        journal.append(Swap(1, 2, from_frame=n % 10))


def _lines(path: Path) -> int:
    return path.read_bytes().count(b"\n") if path.exists() else 0


def _kill_when(proc: multiprocessing.process.BaseProcess, ready, *, pause: float = 0.0) -> None:
    deadline = time.monotonic() + 20.0
    while not ready() and time.monotonic() < deadline:
        time.sleep(0.002)
    time.sleep(pause)
    assert proc.pid is not None
    os.kill(proc.pid, signal.SIGKILL)
    proc.join()
    assert proc.exitcode == -signal.SIGKILL


# Fork so that the writer starts in milliseconds (a fresh interpreter spends seconds importing torch).
_fork = multiprocessing.get_context("fork")


def test_a_writer_killed_mid_line_leaves_a_readable_journal_that_takes_more_edits(tmp_path: Path):
    path = tmp_path / JOURNAL_NAME
    proc = _fork.Process(target=_write_half_a_line_then_wait, args=(str(path),))
    proc.start()
    torn = b'{"seq":2,"op":"edit","edit":{"op":"swap","id_a":1,'
    _kill_when(proc, lambda: path.exists() and path.read_bytes().endswith(torn))
    base = base_tracks()
    assert [e.edit for e in Journal(path).entries()] == [Swap(1, 2), Relabel(3, 5)]
    journal = Journal(path, base=base)
    journal.append(Delete(5))
    assert [e.seq for e in Journal(path).entries()] == [0, 1, 2]
    assert path.read_bytes().count(b"\n") == 3 and torn not in path.read_bytes()  # the torn line is cut off
    assert Journal(path).apply(base) == Delete(5).apply(Relabel(3, 5).apply(Swap(1, 2).apply(base)))


def test_writers_killed_at_random_moments_leave_a_consistent_prefix(tmp_path: Path):
    path = tmp_path / JOURNAL_NAME
    rng = random.Random(0)
    base = base_tracks()
    for _ in range(4):
        before = len(Journal(path).entries())
        proc = _fork.Process(target=_append_forever, args=(str(path),))
        proc.start()
        # let it append a few lines, then kill it at a random moment of the next appends
        target = before + rng.randint(1, 6)
        _kill_when(proc, lambda target=target: _lines(path) >= target, pause=rng.uniform(0, 0.01))
        entries = Journal(path).entries()
        assert len(entries) >= target
        # every line is the one the writer meant to append at that position
        assert [e.edit for e in entries] == [Swap(1, 2, from_frame=n % 10) for n in range(len(entries))]
    journal = Journal(path, base=base)
    n = len(journal.entries())
    journal.append(Relabel(3, 8))
    assert len(Journal(path).entries()) == n + 1
    expected = base
    for k in range(n):
        expected = Swap(1, 2, from_frame=k % 10).apply(expected)
    assert Journal(path).apply(base) == Relabel(3, 8).apply(expected)

"""``voxeltrack review`` and the review log of ``voxeltrack export``, as a user calls them (a subprocess)."""

import json
import subprocess
import sys
from pathlib import Path

from voxeltrack.io.journal import Journal
from voxeltrack.io.reviews import REVIEW_NAME, ReviewState, write_state
from voxeltrack.review import Flag

from .review_scenes import SWAP_AT, with_errors, write_store


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "voxeltrack.cli", *args], capture_output=True, text=True, timeout=300)


def _session(tmp_path: Path) -> Path:
    session = tmp_path / "demo"
    write_store(session / "results", with_errors())
    return session


def test_review_json_lists_flags_most_severe_first(tmp_path: Path):
    session = _session(tmp_path)
    result = _run("review", str(session), "--json")
    assert result.returncode == 0, result.stderr
    flags = json.loads(result.stdout)["flags"]
    assert all(set(f) == {"id", "kind", "first_frame", "last_frame", "tracks", "severity", "suggestion"} for f in flags)
    assert [f["severity"] for f in flags] == sorted((f["severity"] for f in flags), reverse=True)
    assert (flags[0]["kind"], flags[0]["first_frame"], flags[0]["tracks"]) == ("identity", SWAP_AT, [1, 2])
    assert flags[0]["suggestion"] == {"op": "swap", "id_a": 1, "id_b": 2, "from_frame": SWAP_AT, "to_frame": None}
    text = _run("review", str(session))
    assert text.returncode == 0 and "swap tracks 1 and 2 from frame 20 on" in text.stdout


def test_review_follows_the_journal_and_the_dismissals(tmp_path: Path):
    session = _session(tmp_path)
    flags = json.loads(_run("review", str(session), "--json").stdout)["flags"]
    ghost = next(f for f in flags if f["kind"] == "ghost")
    flag = Flag(ghost["id"], "ghost", ghost["first_frame"], ghost["last_frame"], (3,), 0.8, ghost["suggestion"], "")
    write_state(session / REVIEW_NAME, ReviewState({}).with_entry(flag, "dismissed"))
    journal = Journal(session / "edits.jsonl", base=with_errors())
    from voxeltrack.edits import Swap

    journal.append(Swap(1, 2, from_frame=SWAP_AT))
    left = json.loads(_run("review", str(session), "--json").stdout)["flags"]
    assert not [f for f in left if f["kind"] in ("identity", "ghost")]


def test_export_writes_the_review_log_beside_the_tracks(tmp_path: Path):
    session = _session(tmp_path)
    out = tmp_path / "export" / "tracks.json"
    out.parent.mkdir()
    result = _run("export", str(session), "--format", "json", "--out", str(out))
    assert result.returncode == 0, result.stderr
    log = json.loads((tmp_path / "export" / "tracks.review.json").read_text())
    assert log["format"] == "voxeltrack.review-log/1" and log["counts"]["open"] == len(log["flags"]) > 0
    folder = tmp_path / "trc"
    assert _run("export", str(session), "--format", "trc", "--out", str(folder)).returncode == 0
    assert json.loads((tmp_path / "trc.review.json").read_text())["counts"] == log["counts"]


def test_review_of_a_folder_without_results_is_one_line(tmp_path: Path):
    result = _run("review", str(tmp_path / "nothing"))
    lines = [line for line in result.stderr.splitlines() if line.startswith("voxeltrack:")]
    assert result.returncode == 2 and len(lines) == 1 and "meta.json" in lines[0]

"""The one progress printer of the commands."""

from __future__ import annotations

from voxeltrack.progress import ProgressPrinter


def test_progress_off_a_terminal_prints_a_line_every_ten_percent_and_at_the_end(capsys):
    with ProgressPrinter("demo") as progress:
        for done in range(1, 38):
            progress("frames", done, 37)
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 11 and lines[0].startswith("demo: frames 1/37 (")
    assert lines[-1].startswith("demo: frames 37/37 (") and lines[-1].endswith("/s)")

"""``voxeltrack bench NAME``: each bench reads only its own options, never the outer command line."""

import sys

from voxeltrack import cli


def test_bench_results_reads_only_its_own_options(monkeypatch, capsys):
    argv = ["bench", "results", "--frames", "3"]
    monkeypatch.setattr(sys, "argv", ["voxeltrack", *argv])
    assert cli.main(argv) == 0
    assert "3 frames of" in capsys.readouterr().out

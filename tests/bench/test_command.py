"""``voxeltrack bench NAME``: each bench reads only its own options, never the outer command line."""

import sys

from voxeltrack import cli


def test_bench_results_reads_only_its_own_options(monkeypatch, capsys):
    argv = ["bench", "results", "--frames", "3"]
    monkeypatch.setattr(sys, "argv", ["voxeltrack", *argv])
    assert cli.main(argv) == 0
    assert "3 frames of" in capsys.readouterr().out


def test_every_bench_declares_its_options_and_a_run():
    from voxeltrack.bench import BENCHES, bench_module, parser_of

    for name in BENCHES:
        assert callable(bench_module(name).run)
        parser_of(name).parse_args([])  # every option has a default


def test_unknown_bench_names_the_choices():
    import pytest

    with pytest.raises(SystemExit, match="choose from 3d, real"):
        cli.main(["bench", "nosuch"])

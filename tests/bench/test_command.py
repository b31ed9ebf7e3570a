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


def test_bench_all_runs_every_bench_but_dask_at_its_own_defaults(monkeypatch, capsys):
    import types

    from voxeltrack import bench

    def fake(name: str) -> types.SimpleNamespace:
        return types.SimpleNamespace(
            add_arguments=lambda parser: parser.add_argument("--frames", type=int, default=7),
            run=lambda args: f"table of {name} at {args.frames} frames",
        )

    monkeypatch.setattr(bench, "bench_module", fake)
    monkeypatch.setattr(sys, "argv", ["voxeltrack", "bench", "all"])
    assert cli.main(["bench", "all"]) == 0
    out = capsys.readouterr().out
    assert [line for line in out.splitlines() if line] == [
        f"table of {name} at 7 frames" for name, info in bench.BENCHES.items() if info.in_all
    ]
    assert "dask" not in out

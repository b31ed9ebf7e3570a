"""Where files live: one place, the environment read only by the entry points that pass it in."""

from pathlib import Path

from voxeltrack.paths import DEFAULT_WEIGHTS, cache_dir, default_cache_dir


def test_cache_dir_is_the_environments_when_set_else_the_default(tmp_path):
    assert cache_dir({"VOXELTRACK_CACHE": str(tmp_path)}) == tmp_path
    assert cache_dir({"VOXELTRACK_CACHE": ""}) == default_cache_dir() == Path.home() / ".cache" / "voxeltrack"
    assert cache_dir({}) == default_cache_dir()


def test_the_shipped_weights_are_inside_the_package():
    assert DEFAULT_WEIGHTS.is_file() and DEFAULT_WEIGHTS.parent.parent.name == "voxeltrack"

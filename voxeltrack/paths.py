"""Where VoxelTrack's files live, resolved in one place: the shipped weights, the cache of fetched models and
demo data, and the shared data folder beside a checkout.

The library reads no environment variables: an entry point (the ``voxeltrack`` command, the app) turns its
environment into a path with ``cache_dir(os.environ)`` and passes that down.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

CACHE_ENV = "VOXELTRACK_CACHE"
WEIGHTS_DIR = Path(__file__).parent / "weights"  # package data: the wheel ships these files
DEFAULT_WEIGHTS = WEIGHTS_DIR / "voxeltrack3d.pt"
# The checkout the package runs from (benchmarks read its test fixtures); an installed wheel has none.
REPO_ROOT = Path(__file__).resolve().parents[1]


def default_cache_dir() -> Path:
    """``~/.cache/voxeltrack``: where fetched models (``models/``) and demo data (``demos/``) live."""
    return Path.home() / ".cache" / "voxeltrack"


def cache_dir(environ: Mapping[str, str]) -> Path:
    """The cache an entry point uses: ``$VOXELTRACK_CACHE`` when set and not empty, else the default."""
    value = environ.get(CACHE_ENV)
    return Path(value) if value else default_cache_dir()


def default_shared() -> Path:
    """The shared data folder beside the repository, if there is one (benchmarks and training read it)."""
    return REPO_ROOT.parent / "shared"

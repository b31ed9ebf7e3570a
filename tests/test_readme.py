"""The README's stage table points at folders and modules that exist."""

import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def test_every_path_in_the_readmes_stage_table_exists():
    text = (REPO / "README.md").read_text()
    table = text[text.index("| stage | module |") :].split("\n\n")[0]
    paths = [p for p in re.findall(r"`([^`]+)`", table) if "/" in p or p.endswith(".py")]
    assert len(paths) > 20
    missing = []
    for path in paths:
        # a bare name continues the row's folder: `voxeltrack/occlusion.py`, `appearance.py`
        found = (REPO / path).exists() or (REPO / "voxeltrack" / path).exists()
        found = found or (REPO / "voxeltrack" / "training" / path).exists()
        missing += [] if found else [path]
    assert not missing, f"README names {missing}"

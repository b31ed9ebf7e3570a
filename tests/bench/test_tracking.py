"""The tracking ablation runs end to end on a tiny sequence and prints the paper's table rows."""

from __future__ import annotations

from voxeltrack.bench.tracking import ROWS, format_table, run_ablation
from voxeltrack.training.sequences import SequenceConfig

TINY = SequenceConfig(num_people=3, num_frames=25, image_size=(258, 194), feature_dim=8, num_cameras=3)


def test_ablation_gives_one_scored_row_per_cue_set():
    table = run_ablation(0, sequence=TINY)
    assert [row.name for row in table] == list(ROWS)
    for row in table:
        assert 0.0 < row.scores.idf1 <= 1.0 and row.scores.mota <= 1.0
        assert row.ms_median > 0.0 and row.scores.num_objects > 0
    text = format_table(table)
    assert "Re-ID + occlusion + 3D poses" in text and "IDF1" in text

import torch

from voxeltrack.arn import ARN, cube_offsets, index_to_offset, resample_into_windows, soft_argmax3d
from voxeltrack.peaks import PeakConfig, find_peaks


def test_soft_argmax_exact_on_delta_volume():
    logits = torch.full((2, 3, 8, 9, 10), -1e4)
    logits[0, 0, 3, 4, 5] = 0
    logits[1, 2, 7, 0, 9] = 0
    idx = soft_argmax3d(logits)
    assert torch.allclose(idx[0, 0], torch.tensor([3.0, 4.0, 5.0]))
    assert torch.allclose(idx[1, 2], torch.tensor([7.0, 0.0, 9.0]))


def test_soft_argmax_of_symmetric_blob_is_its_centre():
    r = torch.arange(16.0)
    g = torch.stack(torch.meshgrid(r, r, r, indexing="ij"), -1)
    centre = torch.tensor([6.3, 8.7, 7.5])
    logits = -((g - centre) ** 2).sum(-1) / 2
    assert torch.allclose(soft_argmax3d(logits), centre, atol=1e-3)


def test_cube_offsets_are_voxel_centres():
    off = cube_offsets(2000.0, 16)
    assert torch.allclose(off[0], torch.tensor([-937.5, -937.5, -937.5]))
    assert torch.allclose(index_to_offset(torch.tensor([15.0, 15.0, 15.0]), 2000.0, 16), torch.tensor([937.5] * 3))


def test_resample_into_windows_reads_the_right_voxel():
    logits = torch.zeros(1, 2, 4, 4, 4)
    logits[0, 1, 1, 2, 3] = 5.0
    out = resample_into_windows(logits, torch.tensor([[[[1.0, 2.0, 3.0]], [[1.0, 2.0, 3.0]]]]))
    assert torch.allclose(out, torch.tensor([[[0.0], [5.0]]]))


def test_arn_gradients_flow_to_both_steps():
    arn = ARN()
    logits, off = arn.coarse(torch.rand(2, 15, 16, 16, 16))
    fine = arn.fine(torch.rand(2, 15, 2, 8, 8, 8))
    (off.sum() + fine.sum()).backward()
    assert all(p.grad is not None for p in arn.parameters())


def test_peaks_are_local_maxima_with_subvoxel_refinement():
    heat = torch.zeros(10, 10, 10)
    heat[2, 3, 4] = 1.0
    heat[3, 3, 4] = 1.0  # a plateau of two: the refined peak lies between them
    heat[7, 7, 7] = 0.6
    heat[7, 7, 8] = 0.2
    index, score = find_peaks(heat, PeakConfig(threshold=0.3))
    assert len(score) == 2
    assert torch.allclose(index[0], torch.tensor([2.5, 3.0, 4.0]))
    assert torch.allclose(score, torch.tensor([1.0, 0.6]))
    assert index[1][2] > 7.0


def test_peaks_among_sparse_sites_equal_the_dense_search():
    gen = torch.Generator().manual_seed(0)
    for _ in range(20):
        heat = torch.zeros(12, 9, 7)
        sites = torch.unique(torch.randint(0, 7, (300, 3), generator=gen), dim=0)
        # Coarse values make ties (plateaus) common, the case where the two searches could disagree.
        heat[sites[:, 0], sites[:, 1], sites[:, 2]] = torch.randint(0, 6, (len(sites),), generator=gen) / 5.0
        cfg = PeakConfig(threshold=0.3, max_people=50)
        dense_index, dense_score = find_peaks(heat, cfg)
        sparse_index, sparse_score = find_peaks(heat, cfg, sites=sites)
        assert len(dense_score) > 1
        assert torch.equal(dense_score, sparse_score)
        assert torch.equal(dense_index, sparse_index)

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

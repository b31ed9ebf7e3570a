import torch

from voxeltrack.jen import JEN, JENConfig, gaussian_targets


def test_sparse_jen_equals_dense_layer_on_active_sites():
    torch.manual_seed(0)
    # One layer: submanifold and dense convolution agree exactly where the input is active.
    jen = JEN(JENConfig(width=8, dilations=(1,))).double()
    dense = torch.zeros(1, 15, 9, 8, 7, dtype=torch.float64)
    coords = torch.tensor([[1, 1, 1], [1, 2, 1], [4, 4, 4], [8, 7, 6], [0, 0, 0]])
    feats = torch.rand(len(coords), 15, dtype=torch.float64)
    dense[0, :, coords[:, 0], coords[:, 1], coords[:, 2]] = feats.T
    out_dense = jen.forward_dense(dense)[0][:, coords[:, 0], coords[:, 1], coords[:, 2]].T
    out_sparse = jen.forward_sparse(feats, coords, (9, 8, 7))
    assert torch.allclose(out_dense, out_sparse, atol=1e-10)


def test_gaussian_targets_peak_at_joints_and_take_max_over_people():
    coords = torch.tensor([[2, 2, 2], [5, 5, 5], [3, 2, 2]])
    joints = torch.zeros(2, 15, 3)
    joints[0] = 2.0
    joints[1] = 5.0
    t = gaussian_targets(joints, coords, sigma_voxels=1.0)
    assert torch.allclose(t[0], torch.ones(15))
    assert torch.allclose(t[1], torch.ones(15))
    assert torch.allclose(t[2], torch.full((15,), float(torch.exp(torch.tensor(-0.5)))))

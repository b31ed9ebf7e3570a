import pytest
import torch
import torch.nn as nn
import torch.nn.functional as F

from voxeltrack import sparse
from voxeltrack.sparse import (
    SparseInputError,
    SparseVolume,
    SubMConv3d,
    downsampled_shape,
    kernel_offsets,
    neighbour_table,
    sparse_downsample,
    sparse_upsample,
    submanifold_conv3d,
)


def _random_sparse(shape, channels, *, occupancy=0.3, dtype=torch.float64, seed=0) -> SparseVolume:
    g = torch.Generator().manual_seed(seed)
    active = torch.rand(shape, generator=g) < occupancy
    dense = torch.randn((channels, *shape), generator=g, dtype=dtype) * active
    # randn can be exactly zero nowhere in practice, so every active voxel stays active
    return SparseVolume(coords=active.nonzero(), features=dense[:, active].T.contiguous(), shape=shape)


def _not_none(t: torch.Tensor | None) -> torch.Tensor:
    assert t is not None
    return t


def _dense_at_sites(vol: SparseVolume, weight, bias, dilation=1) -> torch.Tensor:
    k = weight.shape[-1]
    out = F.conv3d(vol.to_dense()[None], weight, bias, padding=dilation * (k // 2), dilation=dilation)[0]
    c = vol.coords
    return out[:, c[:, 0], c[:, 1], c[:, 2]].T  # (N, Cout)


@pytest.mark.parametrize("dtype, tol", [(torch.float64, 1e-10), (torch.float32, 1e-5)])
@pytest.mark.parametrize(
    "cin, cout, k, dilation", [(1, 1, 3, 1), (3, 5, 3, 1), (4, 2, 1, 1), (2, 3, 3, 2), (2, 2, 5, 1)]
)
def test_submanifold_conv_equals_dense_conv_on_active_sites(dtype, tol, cin, cout, k, dilation):
    shape = (6, 5, 7)
    vol = _random_sparse(shape, cin, dtype=dtype, seed=cin * 10 + cout)
    g = torch.Generator().manual_seed(1)
    weight = torch.randn((cout, cin, k, k, k), generator=g, dtype=dtype)
    bias = torch.randn((cout,), generator=g, dtype=dtype)
    for method in ("grid", "sorted"):
        table = neighbour_table(vol.coords, shape, k, dilation, method=method)
        sparse = submanifold_conv3d(vol.features, table, weight, bias)
        dense = _dense_at_sites(vol, weight, bias, dilation)
        scale = dense.abs().max().item()
        assert torch.allclose(sparse, dense, rtol=0, atol=tol * max(scale, 1.0)), method


def test_neighbour_table_correct_at_volume_borders():
    shape = (3, 2, 4)
    # every voxel active, in a shuffled order, so borders and corners are all exercised
    all_coords = torch.stack(torch.meshgrid(*[torch.arange(s) for s in shape], indexing="ij"), -1).reshape(-1, 3)
    coords = all_coords[torch.randperm(len(all_coords), generator=torch.Generator().manual_seed(0))]
    offsets = kernel_offsets(3)
    N = len(coords)
    for method in ("grid", "sorted"):
        table = neighbour_table(coords, shape, 3, method=method)
        assert table.shape == (N, 27)
        for i in range(N):
            for o in range(27):
                q = coords[i] + offsets[o]
                inside = bool(((q >= 0) & (q < torch.tensor(shape))).all())
                if inside:
                    j = int(table[i, o])
                    assert j < N and torch.equal(coords[j], q)
                else:
                    assert int(table[i, o]) == N


def test_neighbour_table_methods_agree_and_mark_inactive_neighbours():
    vol = _random_sparse((9, 8, 5), 1, occupancy=0.2, seed=3)
    grid = neighbour_table(vol.coords, vol.shape, 3, method="grid")
    srt = neighbour_table(vol.coords, vol.shape, 3, method="sorted")
    assert torch.equal(grid, srt)
    assert torch.equal(grid[:, 13], torch.arange(vol.num_sites))  # the centre tap is the site itself
    assert (grid == vol.num_sites).any()  # at 20 % occupancy some neighbours are inactive


def test_neighbour_table_of_empty_site_set():
    coords = torch.zeros((0, 3), dtype=torch.int64)
    for method in ("grid", "sorted"):
        assert neighbour_table(coords, (4, 4, 4), 3, method=method).shape == (0, 27)
    out = submanifold_conv3d(torch.zeros((0, 2)), torch.zeros((0, 27), dtype=torch.int64), torch.zeros(3, 2, 3, 3, 3))
    assert out.shape == (0, 3)


def test_submanifold_conv_gradcheck():
    vol = _random_sparse((4, 3, 3), 2, occupancy=0.5, seed=5)
    table = neighbour_table(vol.coords, vol.shape, 3)
    g = torch.Generator().manual_seed(2)
    features = vol.features.clone().requires_grad_()
    weight = torch.randn((3, 2, 3, 3, 3), generator=g, dtype=torch.float64, requires_grad=True)
    bias = torch.randn((3,), generator=g, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda f, w, b: submanifold_conv3d(f, table, w, b), (features, weight, bias))


def test_sparse_gradients_equal_dense_gradients():
    vol = _random_sparse((5, 4, 6), 3, occupancy=0.4, seed=7)
    table = neighbour_table(vol.coords, vol.shape, 3)
    conv = nn.Conv3d(3, 4, 3, padding=1).double()
    layer = SubMConv3d.from_dense_conv(conv)
    features = vol.features.clone().requires_grad_()
    g = torch.randn((vol.num_sites, 4), dtype=torch.float64, generator=torch.Generator().manual_seed(1))
    (layer(features, table) * g).sum().backward()

    dense = vol.to_dense()[None].requires_grad_()
    c = vol.coords
    out = conv(dense)[0][:, c[:, 0], c[:, 1], c[:, 2]].T
    (out * g).sum().backward()
    assert layer.bias is not None and conv.bias is not None
    grads = [features.grad, dense.grad, layer.weight.grad, conv.weight.grad, layer.bias.grad, conv.bias.grad]
    f_grad, d_grad, lw_grad, cw_grad, lb_grad, cb_grad = (_not_none(t) for t in grads)
    assert torch.allclose(f_grad, d_grad[0][:, c[:, 0], c[:, 1], c[:, 2]].T, atol=1e-10)
    assert torch.allclose(lw_grad, cw_grad, atol=1e-10)
    assert torch.allclose(lb_grad, cb_grad, atol=1e-10)


def test_subm_conv3d_weights_round_trip_through_conv3d():
    conv = nn.Conv3d(2, 3, 3, padding=1, dilation=1)
    layer = SubMConv3d.from_dense_conv(conv)
    assert torch.equal(layer.weight, conv.weight)
    assert torch.equal(_not_none(layer.bias), _not_none(conv.bias))
    back = layer.to_dense_conv()
    assert back.padding == (1, 1, 1) and torch.equal(back.weight, conv.weight)
    assert set(layer.state_dict()) == set(conv.state_dict())


def test_from_dense_conv_rejects_strided_conv():
    with pytest.raises(SparseInputError, match="stride"):
        SubMConv3d.from_dense_conv(nn.Conv3d(2, 3, 3, padding=1, stride=2))
    with pytest.raises(SparseInputError, match="padding"):
        SubMConv3d.from_dense_conv(nn.Conv3d(2, 3, 3, padding=0))


def test_from_dense_to_dense_round_trip_after_threshold():
    g = torch.Generator().manual_seed(0)
    dense = torch.rand((3, 5, 6, 4), generator=g)
    vol = SparseVolume.from_dense(dense, threshold=0.8)
    expected = dense * (dense > 0.8)
    assert torch.equal(vol.to_dense(), expected)
    assert torch.equal(vol.coords, (expected.amax(0) > 0).nonzero())
    assert vol.features.shape == (vol.num_sites, 3)
    assert 0 < vol.num_sites < 5 * 6 * 4


def test_sparse_volume_rejects_coords_outside_shape():
    with pytest.raises(SparseInputError, match="outside"):
        SparseVolume(coords=torch.tensor([[0, 0, 4]]), features=torch.zeros((1, 2)), shape=(4, 4, 4))
    with pytest.raises(SparseInputError, match="int64"):
        neighbour_table(torch.zeros((2, 3), dtype=torch.int32), (4, 4, 4))


def test_blocked_gather_gives_the_same_outputs_and_gradients(monkeypatch):
    vol = _random_sparse((6, 5, 7), 3, occupancy=0.4, seed=11)
    table = neighbour_table(vol.coords, vol.shape, 3)
    layer = SubMConv3d(3, 2).double()
    features = vol.features.clone().requires_grad_()

    def run():
        features.grad = None
        layer.zero_grad()
        out = layer(features, table)
        (out * torch.arange(out.numel(), dtype=out.dtype).view_as(out)).sum().backward()
        return out.detach(), _not_none(features.grad), _not_none(layer.weight.grad)

    whole = run()
    monkeypatch.setattr(sparse, "_BLOCK_BYTES", 27 * 3 * 8 * 5)  # blocks of 5 sites, the last one partial
    blocked = run()
    for a, b in zip(whole, blocked, strict=True):
        assert torch.allclose(a, b, atol=1e-12)


def test_downsample_max_equals_dense_max_pool_for_nonnegative_features():
    vol = _random_sparse((7, 6, 5), 3, occupancy=0.3, seed=13)
    features = vol.features.abs()
    coarse, pooled, parent = sparse_downsample(vol.coords, features, 2, shape=vol.shape)
    dense = F.max_pool3d(vol.replace(features).to_dense()[None], 2, ceil_mode=True)[0]
    assert downsampled_shape(vol.shape, 2) == tuple(dense.shape[1:]) == (4, 3, 3)
    # the coarse sites are exactly the blocks with an active site
    assert torch.equal(coarse, (dense.amax(0) > 0).nonzero())
    assert torch.equal(pooled, dense[:, coarse[:, 0], coarse[:, 1], coarse[:, 2]].T)
    assert torch.equal(coarse[parent], vol.coords // 2)


def test_downsample_mean_averages_active_sites_and_upsample_copies_parents():
    coords = torch.tensor([[0, 0, 0], [1, 1, 1], [2, 0, 0], [3, 3, 3]])
    features = torch.tensor([[1.0, -2.0], [3.0, 4.0], [5.0, 6.0], [-7.0, 8.0]])
    coarse, pooled, parent = sparse_downsample(coords, features, 2, shape=(4, 4, 4), reduce="mean")
    assert coarse.tolist() == [[0, 0, 0], [1, 0, 0], [1, 1, 1]]
    assert pooled.tolist() == [[2.0, 1.0], [5.0, 6.0], [-7.0, 8.0]]
    assert sparse_upsample(pooled, parent).tolist() == [[2.0, 1.0], [2.0, 1.0], [5.0, 6.0], [-7.0, 8.0]]
    _, pooled_max, _ = sparse_downsample(coords, features, 2, shape=(4, 4, 4), reduce="max")
    assert pooled_max.tolist() == [[3.0, 4.0], [5.0, 6.0], [-7.0, 8.0]]  # negatives kept: active sites only


def test_batch_by_stacking_along_x_with_a_gap_equals_per_sample_convolution():
    a = _random_sparse((4, 5, 3), 2, occupancy=0.6, seed=21)
    b = _random_sparse((4, 5, 3), 2, occupancy=0.6, seed=22)
    weight = torch.randn((3, 2, 3, 3, 3), dtype=torch.float64)
    reach = 1
    shift = torch.tensor([4 + reach, 0, 0])
    coords = torch.cat([a.coords, b.coords + shift])
    table = neighbour_table(coords, (2 * (4 + reach), 5, 3), 3)
    out = submanifold_conv3d(torch.cat([a.features, b.features]), table, weight)
    each = [submanifold_conv3d(v.features, neighbour_table(v.coords, v.shape, 3), weight) for v in (a, b)]
    assert torch.allclose(out, torch.cat(each), atol=1e-12)


def test_neighbour_table_rejects_repeated_sites():
    coords = torch.tensor([[1, 2, 3], [0, 0, 0], [1, 2, 3]])
    for method in ("grid", "sorted"):
        with pytest.raises(SparseInputError, match="repeated"):
            neighbour_table(coords, (4, 4, 4), method=method)

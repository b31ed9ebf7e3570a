"""Submanifold sparse 3D convolution in plain torch.

A feature volume (C, X, Y, Z) that is mostly zero is stored as its active sites: integer voxel indices
``coords`` (N, 3) in (x, y, z) order, matching the volume's ``[..., X, Y, Z]`` indexing, and their
``features`` (N, C). A submanifold convolution computes outputs only at the active sites and reads inputs only
from them, so the active set never grows from layer to layer (Graham et al., "3D Semantic Segmentation with
Submanifold Sparse Convolutional Networks", 2018).

Exactness: at every active site, ``submanifold_conv3d`` equals ``F.conv3d(dense, weight, bias,
padding=dilation * (k // 2), dilation=dilation)`` where ``dense`` is the input scattered into a zero volume.
The weight has ``nn.Conv3d``'s layout (Cout, Cin, kx, ky, kz) and meaning (cross-correlation: tap (a, b, c)
reads the input at offset ``dilation * (a - k // 2, b - k // 2, c - k // 2)``), so the same trained weights
run dense or sparse.

Per active-site set (once per frame), ``neighbour_table`` lists, for every site and every kernel tap, the
row of the neighbour in ``coords`` or ``N`` (one past the end) where the neighbour is inactive or outside the
volume. ``N`` points at a zero row appended to the features, which turns the convolution into one gather and
one matmul with no masking.

A batch of volumes needs no code either: shift sample b's coords by ``b * (X + dilation * (k // 2))`` along
x and build one table in the stacked shape (B * (X + reach), Y, Z); the gap keeps samples apart.

Sparse batch normalisation needs no code: it is ``nn.BatchNorm1d(C)`` applied to ``features`` (N, C), since
the statistics are over active sites only, and so are ReLU and other pointwise layers.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import torch
import torch.nn as nn

TableMethod = Literal["auto", "grid", "sorted"]
Reduce = Literal["max", "mean"]

# The dense lookup grid is faster than sorted keys at every size measured (up to 480x272x64 voxels), so it
# is the default up to this size: 16 M voxels are a 128 MB int64 grid, about the memory we allow it.
_GRID_MAX_VOXELS = 16_000_000


class SparseInputError(ValueError):
    """Sparse-volume inputs with the wrong shape, dtype or range (tensors, not files: no path to name)."""


@dataclass(frozen=True)
class SparseVolume:
    """Active sites of a (C, X, Y, Z) feature volume: voxel indices (x, y, z) and their features."""

    coords: torch.Tensor  # (N, 3) int64, 0 <= coords < shape
    features: torch.Tensor  # (N, C)
    shape: tuple[int, int, int]  # (X, Y, Z)

    def __post_init__(self) -> None:
        object.__setattr__(self, "shape", tuple(int(s) for s in self.shape))
        if len(self.shape) != 3:
            raise SparseInputError(f"SparseVolume shape must be (X, Y, Z), got {self.shape}")
        _check_coords(self.coords, self.shape)
        if self.features.ndim != 2 or self.features.shape[0] != self.coords.shape[0]:
            raise SparseInputError(
                f"SparseVolume features must be (N, C) with N = {self.coords.shape[0]} sites, "
                f"got {tuple(self.features.shape)}"
            )

    @property
    def num_sites(self) -> int:
        return int(self.coords.shape[0])

    @property
    def num_channels(self) -> int:
        return int(self.features.shape[1])

    @classmethod
    def from_dense(cls, dense: torch.Tensor, threshold: float = 0.0) -> SparseVolume:
        """Active sites of ``dense`` (C, X, Y, Z): values ``<= threshold`` are zeroed, and a voxel is active
        where any channel is non-zero after that (for ``threshold >= 0``: where any channel > threshold)."""
        if dense.ndim != 4:
            raise SparseInputError(f"from_dense expects a (C, X, Y, Z) volume, got {tuple(dense.shape)}")
        kept = torch.where(dense > threshold, dense, torch.zeros((), dtype=dense.dtype))
        active = (kept != 0).any(dim=0)  # (X, Y, Z)
        coords = active.nonzero()  # (N, 3), row-major order
        features = kept[:, coords[:, 0], coords[:, 1], coords[:, 2]].T.contiguous()  # (N, C)
        return cls(coords=coords, features=features, shape=tuple(dense.shape[1:]))  # type: ignore[arg-type]

    def to_dense(self) -> torch.Tensor:
        """(C, X, Y, Z) volume, zero at inactive voxels."""
        C = self.num_channels
        dense = self.features.new_zeros((C, *self.shape))
        c = self.coords
        dense[:, c[:, 0], c[:, 1], c[:, 2]] = self.features.T
        return dense

    def replace(self, features: torch.Tensor) -> SparseVolume:
        """The same sites with new features (N, C')."""
        return SparseVolume(coords=self.coords, features=features, shape=self.shape)


def _check_coords(coords: torch.Tensor, shape: tuple[int, ...]) -> None:
    if coords.ndim != 2 or coords.shape[1] != 3 or coords.dtype != torch.int64:
        raise SparseInputError(f"coords must be an (N, 3) int64 tensor, got {tuple(coords.shape)} {coords.dtype}")
    if coords.shape[0] and (bool((coords < 0).any()) or bool((coords >= torch.tensor(shape, dtype=torch.int64)).any())):
        raise SparseInputError(f"coords outside the volume of shape {tuple(shape)}")


def kernel_offsets(kernel_size: int = 3, dilation: int = 1) -> torch.Tensor:
    """(K^3, 3) int64 voxel offsets of the kernel taps in ``nn.Conv3d`` weight order (kx slowest, kz fastest).

    Tap ``o = (a * k + b) * k + c`` reads the input at ``dilation * (a, b, c) - dilation * (k // 2)``.
    """
    if kernel_size < 1 or kernel_size % 2 == 0:
        raise SparseInputError(f"kernel_size must be odd and positive, got {kernel_size}")
    if dilation < 1:
        raise SparseInputError(f"dilation must be positive, got {dilation}")
    r = torch.arange(kernel_size, dtype=torch.int64) - kernel_size // 2
    grid = torch.stack(torch.meshgrid(r, r, r, indexing="ij"), dim=-1)  # (k, k, k, 3)
    return grid.reshape(-1, 3) * dilation


def neighbour_table(
    coords: torch.Tensor,
    shape: tuple[int, int, int],
    kernel_size: int = 3,
    dilation: int = 1,
    *,
    method: TableMethod = "auto",
) -> torch.Tensor:
    """Row in ``coords`` of each site's neighbour at each kernel tap, (N, K^3) int64; ``N`` where absent.

    coords (N, 3) int64 unique voxel indices inside ``shape`` (X, Y, Z). ``method``: "grid" fills a dense
    int64 lookup volume (8 bytes per voxel; the fastest), "sorted" binary-searches the sorted linear indices
    (memory independent of the volume), "auto" takes "grid" up to 16 M voxels.
    """
    shape = tuple(int(s) for s in shape)  # type: ignore[assignment]
    _check_coords(coords, shape)
    if method not in ("auto", "grid", "sorted"):
        raise SparseInputError(f"method must be one of 'auto', 'grid', 'sorted', got {method!r}")
    N = coords.shape[0]
    offsets = kernel_offsets(kernel_size, dilation)  # (K, 3)
    # Linear indices in the volume padded by the kernel's reach on every side: every neighbour of an active
    # site has a valid padded index, and the padding is never active, so no bounds checks are needed.
    pad = dilation * (kernel_size // 2)
    X, Y, Z = (s + 2 * pad for s in shape)
    strides = torch.tensor([Y * Z, Z, 1], dtype=torch.int64)
    base = (coords + pad) @ strides  # (N,)
    delta = offsets @ strides  # (K,)
    query = base[:, None] + delta[None, :]  # (N, K)
    if method == "auto":
        method = "grid" if X * Y * Z <= _GRID_MAX_VOXELS else "sorted"
    if method == "grid":
        lookup = torch.full((X * Y * Z,), N, dtype=torch.int64)
        rows = torch.arange(N, dtype=torch.int64)
        lookup[base] = rows
        if not torch.equal(lookup[base], rows):
            raise SparseInputError("coords has repeated voxels; each active site must appear once")
        return lookup.index_select(0, query.reshape(-1)).view(query.shape)
    keys, order = torch.sort(base)
    if bool((keys[1:] == keys[:-1]).any()):
        raise SparseInputError("coords has repeated voxels; each active site must appear once")
    pos = torch.searchsorted(keys, query).clamp_(max=max(N - 1, 0))  # (N, K)
    if N == 0:
        return query.new_zeros((0, offsets.shape[0]))
    found = keys[pos] == query
    return torch.where(found, order[pos], torch.full((), N, dtype=torch.int64))


def submanifold_conv3d(
    features: torch.Tensor,
    table: torch.Tensor,
    weight: torch.Tensor,
    bias: torch.Tensor | None = None,
) -> torch.Tensor:
    """Submanifold convolution: features (N, Cin), table (N, K^3) from ``neighbour_table``, weight
    (Cout, Cin, k, k, k) as ``nn.Conv3d``'s, bias (Cout,) -> (N, Cout) at the same sites.

    Differentiable in features, weight and bias (once: no double backward). The backward pass relies on the
    table being symmetric (site j is i's neighbour at tap o iff i is j's at the opposite tap), which every
    table from ``neighbour_table`` is.
    """
    N, Cin = features.shape
    Cout, wc, kx, ky, kz = weight.shape
    K = kx * ky * kz
    if wc != Cin or not kx == ky == kz:
        raise SparseInputError(
            f"weight {tuple(weight.shape)} does not fit features with {Cin} channels (need Cout, Cin, k, k, k)"
        )
    if table.shape != (N, K):
        raise SparseInputError(f"table {tuple(table.shape)} does not fit {N} sites and a {kx}^3 kernel")
    if table.dtype != torch.int64:
        raise SparseInputError(f"table must be int64, got {table.dtype}")
    return _SubMConv3dFunction.apply(features, table, weight, bias)


# Rows are gathered and multiplied this many bytes of gathered input at a time: a block that stays in the
# L2 cache runs ~3x faster than gathering all (N, K * Cin) at once, which is also a large allocation.
_BLOCK_BYTES = 2 << 20


def _gather_matmul(
    features: torch.Tensor, table: torch.Tensor, w: torch.Tensor, bias: torch.Tensor | None
) -> torch.Tensor:
    """sum over taps o of features[table[:, o]] @ w[o]: features (N, Cin), w (K * Cin, Cout) -> (N, Cout)."""
    N, Cin = features.shape
    K = table.shape[1]
    out = features.new_empty((N, w.shape[1]))
    if K == 1:
        return torch.mm(features, w, out=out) if bias is None else torch.addmm(bias, features, w, out=out)
    padded = torch.cat([features, features.new_zeros((1, Cin))])  # (N + 1, Cin), row N is the absent site
    rows = max(1, _BLOCK_BYTES // (K * Cin * features.element_size()))
    buffer = features.new_empty((rows * K, Cin))
    for s in range(0, N, rows):
        e = min(s + rows, N)
        gathered = torch.index_select(padded, 0, table[s:e].reshape(-1), out=buffer[: (e - s) * K])
        gathered = gathered.view(e - s, K * Cin)
        if bias is None:
            torch.mm(gathered, w, out=out[s:e])
        else:
            torch.addmm(bias, gathered, w, out=out[s:e])
    return out


def _gathered_t_matmul(features: torch.Tensor, table: torch.Tensor, grad_out: torch.Tensor) -> torch.Tensor:
    """sum over sites of features[table[n]]^T grad_out[n]: the weight gradient, (K * Cin, Cout)."""
    N, Cin = features.shape
    K = table.shape[1]
    if K == 1:
        return features.T @ grad_out
    padded = torch.cat([features, features.new_zeros((1, Cin))])
    rows = max(1, _BLOCK_BYTES // (K * Cin * features.element_size()))
    buffer = features.new_empty((rows * K, Cin))
    grad_w = features.new_zeros((K * Cin, grad_out.shape[1]))
    for s in range(0, N, rows):
        e = min(s + rows, N)
        gathered = torch.index_select(padded, 0, table[s:e].reshape(-1), out=buffer[: (e - s) * K])
        torch.addmm(grad_w, gathered.view(e - s, K * Cin).T, grad_out[s:e], out=grad_w)
    return grad_w


class _SubMConv3dFunction(torch.autograd.Function):
    """Blocked gather + matmul; the input gradient is the same convolution with the kernel mirrored and
    transposed (the table is symmetric), so no scatter-add is needed anywhere."""

    @staticmethod
    def forward(ctx, features, table, weight, bias):  # type: ignore[override]
        Cout, Cin, k = weight.shape[:3]
        w = weight.permute(2, 3, 4, 1, 0).reshape(k**3 * Cin, Cout)  # (K * Cin, Cout), tap-major as the table
        ctx.save_for_backward(features, table, weight)
        ctx.has_bias = bias is not None
        return _gather_matmul(features.contiguous(), table, w, bias)

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad_out):  # type: ignore[override]
        features, table, weight = ctx.saved_tensors
        Cout, Cin, k = weight.shape[:3]
        grad_out = grad_out.contiguous()
        grad_features = grad_weight = grad_bias = None
        if ctx.needs_input_grad[0]:
            # tap o of site i reads site j = table[i, o]; j's gradient from it is read at j's tap K - 1 - o
            w_mirror = weight.flip(2, 3, 4).permute(2, 3, 4, 0, 1).reshape(k**3 * Cout, Cin)
            grad_features = _gather_matmul(grad_out, table, w_mirror, None)
        if ctx.needs_input_grad[2]:
            grad_w = _gathered_t_matmul(features.contiguous(), table, grad_out)  # (K * Cin, Cout)
            grad_weight = grad_w.reshape(k, k, k, Cin, Cout).permute(4, 3, 0, 1, 2)
        if ctx.has_bias and ctx.needs_input_grad[3]:
            grad_bias = grad_out.sum(0)
        return grad_features, None, grad_weight, grad_bias


class SubMConv3d(nn.Module):
    """Submanifold 3D convolution holding ``nn.Conv3d``-layout weights; call with features and a table."""

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        kernel_size: int = 3,
        *,
        dilation: int = 1,
        bias: bool = True,
    ) -> None:
        super().__init__()
        # Initialise exactly as nn.Conv3d does, so a sparse network trains like its dense twin.
        conv = nn.Conv3d(in_channels, out_channels, kernel_size, dilation=dilation, bias=bias)
        self.kernel_size = kernel_size
        self.dilation = dilation
        self.weight = nn.Parameter(conv.weight.detach().clone())  # (Cout, Cin, k, k, k)
        self.bias = nn.Parameter(conv.bias.detach().clone()) if conv.bias is not None else None

    @classmethod
    def from_dense_conv(cls, conv: nn.Conv3d) -> SubMConv3d:
        """A sparse layer with a copy of ``conv``'s weights (cubic kernel, stride 1, 'same' padding)."""
        k = conv.kernel_size[0]
        d = conv.dilation[0]
        if (
            len(set(conv.kernel_size)) != 1
            or len(set(conv.dilation)) != 1
            or conv.stride != (1, 1, 1)
            or conv.groups != 1
            or conv.padding not in ((d * (k // 2),) * 3, "same")
        ):
            raise SparseInputError(
                "from_dense_conv needs a cubic, odd, stride-1, ungrouped Conv3d with padding "
                f"dilation * (k // 2), got kernel {conv.kernel_size} stride {conv.stride} "
                f"padding {conv.padding} groups {conv.groups}"
            )
        layer = cls(conv.in_channels, conv.out_channels, k, dilation=d, bias=conv.bias is not None)
        layer.to(dtype=conv.weight.dtype, device=conv.weight.device)
        layer.load_state_dict(conv.state_dict())
        return layer

    def to_dense_conv(self) -> nn.Conv3d:
        """An ``nn.Conv3d`` with a copy of these weights: the same outputs on the zero-filled volume."""
        Cout, Cin = self.weight.shape[:2]
        k, d = self.kernel_size, self.dilation
        conv = nn.Conv3d(Cin, Cout, k, padding=d * (k // 2), dilation=d, bias=self.bias is not None)
        conv.to(dtype=self.weight.dtype, device=self.weight.device)
        conv.load_state_dict(self.state_dict())
        return conv

    def forward(self, features: torch.Tensor, table: torch.Tensor) -> torch.Tensor:
        """features (N, Cin), table (N, k^3) from ``neighbour_table(coords, shape, k, dilation)``
        -> (N, Cout)."""
        return submanifold_conv3d(features, table, self.weight, self.bias)

    def extra_repr(self) -> str:
        Cout, Cin = self.weight.shape[:2]
        k, d, b = self.kernel_size, self.dilation, self.bias is not None
        return f"{Cin}, {Cout}, kernel_size={k}, dilation={d}, bias={b}"


def downsampled_shape(shape: tuple[int, int, int], factor: int = 2) -> tuple[int, int, int]:
    """(X, Y, Z) of the coarse volume: ``ceil(shape / factor)``, so border voxels keep a parent."""
    X, Y, Z = (-(-int(s) // factor) for s in shape)
    return X, Y, Z


def sparse_downsample(
    coords: torch.Tensor,
    features: torch.Tensor,
    factor: int = 2,
    *,
    shape: tuple[int, int, int],
    reduce: Reduce = "max",
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Pool active sites into ``factor``^3 blocks: the coarse site ``coords // factor`` of every active site.

    coords (N, 3), features (N, C) in a volume of ``shape`` -> coarse coords (M, 3) (row-major order, in
    ``downsampled_shape(shape, factor)``), coarse features (M, C) reduced over each block's *active* sites
    ("max" or "mean"), and ``parent`` (N,) int64, the coarse row of each site, for ``sparse_upsample``.

    For features >= 0 (after a ReLU) "max" equals ``F.max_pool3d(dense, factor, ceil_mode=True)`` at the
    coarse sites, since the inactive voxels a dense pool also sees are 0; "mean" is not a dense average pool
    (which divides by factor^3), it averages the active sites only.
    """
    if reduce not in ("max", "mean"):
        raise SparseInputError(f"reduce must be 'max' or 'mean', got {reduce!r}")
    if factor < 1:
        raise SparseInputError(f"factor must be positive, got {factor}")
    _check_coords(coords, shape)
    if features.ndim != 2 or features.shape[0] != coords.shape[0]:
        raise SparseInputError(f"features must be (N, C) with N = {coords.shape[0]}, got {tuple(features.shape)}")
    _, Y, Z = downsampled_shape(shape, factor)
    strides = torch.tensor([Y * Z, Z, 1], dtype=torch.int64)
    keys, parent = torch.unique(torch.div(coords, factor, rounding_mode="floor") @ strides, return_inverse=True)
    coarse = torch.stack([keys // (Y * Z), (keys // Z) % Y, keys % Z], dim=1)  # (M, 3)
    index = parent[:, None].expand(-1, features.shape[1])  # (N, C)
    pooled = features.new_zeros((keys.shape[0], features.shape[1])).scatter_reduce(
        0, index, features, reduce="amax" if reduce == "max" else "mean", include_self=False
    )
    return coarse, pooled, parent


def sparse_upsample(coarse_features: torch.Tensor, parent: torch.Tensor) -> torch.Tensor:
    """Copy each coarse site's features (M, C) back to its fine sites: (N, C), with ``parent`` (N,) from
    ``sparse_downsample`` (the sparse nearest-neighbour upsampling of an encoder-decoder)."""
    return coarse_features.index_select(0, parent)

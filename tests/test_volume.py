import numpy as np
import torch
import torch.nn.functional as F

from voxeltrack.camera import UNSEEN, look_at, project
from voxeltrack.heatmaps import heatmap_size_for, render_keypoints
from voxeltrack.volume import (
    SamplingGrid,
    Space,
    backproject,
    bilinear,
    footprint_cells,
    reach_counts,
    sampling_grid,
)


def _ring(n=4):
    return [
        look_at(
            f"c{i}",
            np.array([5000 * np.cos(a), 5000 * np.sin(a), 2500.0]),
            np.array([0.0, 0.0, 1000.0]),
            focal=900.0,
            image_size=(800, 600),
        )
        for i, a in enumerate(np.linspace(0, 2 * np.pi, n, endpoint=False))
    ]


def test_voxel_centres_and_indices_round_trip():
    space = Space(center=[100.0, -200.0, 1000.0], size=[4000.0, 3000.0, 2000.0], shape=(40, 30, 20))
    centres = space.voxel_centers(torch.float64)
    assert torch.allclose(
        centres[0, 0, 0], torch.tensor([100 - 2000 + 50, -200 - 1500 + 50, 50.0], dtype=torch.float64)
    )
    idx = space.world_to_index(centres.numpy())
    grid = np.stack(np.meshgrid(*[np.arange(n) for n in space.shape], indexing="ij"), -1)
    assert np.allclose(idx, grid)


def test_heatmap_peak_backprojects_to_the_right_voxel():
    cams = _ring()
    space = Space(center=[0.0, 0.0, 1000.0], size=[2000.0, 2000.0, 2000.0], shape=(32, 32, 32))
    joint = np.array([137.0, -260.0, 1130.0])
    maps = []
    for cam in cams:
        px, _ = project(cam, torch.from_numpy(joint)[None])
        kp = np.zeros((1, 15, 3))
        kp[0, 0, :2] = px.numpy()[0]
        kp[0, 0, 2] = 1.0
        maps.append(render_keypoints(kp, image_size=cam.image_size, heatmap_size=heatmap_size_for(cam.image_size)))
    heatmaps = torch.stack(maps)
    grid = sampling_grid(cams, space.voxel_centers(torch.float64).reshape(-1, 3))
    volume = backproject(heatmaps, grid)[:, 0].reshape(space.shape)
    best = np.unravel_index(int(volume.argmax()), space.shape)
    expected = np.round(space.world_to_index(joint)).astype(int)
    assert tuple(best) == tuple(expected)
    assert float(volume.max()) > 0.5  # the voxel centre is up to half a voxel off the joint


def test_backproject_needs_two_views_and_zeroes_weak_values():
    cams = _ring(2)
    space = Space(center=[0.0, 0.0, 1000.0], size=[2000.0, 2000.0, 2000.0], shape=(8, 8, 8))
    grid = sampling_grid(cams, space.voxel_centers(torch.float64).reshape(-1, 3))
    ones = torch.ones(2, 1, 60, 80)
    assert torch.all(backproject(ones, grid) == 1.0)
    one_view = grid.__class__(grid=grid.grid, seen=grid.seen & torch.tensor([[True], [False]]))
    assert torch.all(backproject(ones, one_view) == 0.0)
    weak = torch.full((2, 1, 60, 80), 0.1)
    assert torch.all(backproject(weak, grid) == 0.0)


def test_reach_counts_never_miss_a_sample_that_reaches_the_threshold():
    """Maps with values on and just around the threshold, points anywhere in, on the edge of and outside them:
    every view whose bilinear sample reaches the threshold is counted, and a view whose four pixels around the
    point are all below it is not (the count is the look-up's, not the number of views)."""
    rng = np.random.default_rng(5)
    sizes = [(13, 17), (9, 11), (1, 6)]
    threshold = 0.15
    maps = []
    for h, w in sizes:
        m = rng.uniform(0.0, 0.1, (h, w))
        blob = rng.random((h, w)) < 0.2
        m[blob] = rng.choice([threshold, threshold + 1e-7, threshold - 1e-7, 0.9], blob.sum())
        maps.append(torch.tensor(m, dtype=torch.float32))
    N = 20000
    grid = torch.tensor(rng.uniform(-1.3, 1.3, (len(sizes), N, 2)), dtype=torch.float32)
    grid[:, :2000] = torch.round(grid[:, :2000] * 17) / 17  # on pixel centres and edges
    grid[:, -500:] = UNSEEN
    sampling = SamplingGrid(grid=grid, seen=torch.ones(len(sizes), N, dtype=torch.bool))
    counts = reach_counts(maps, footprint_cells(sampling, sizes), threshold)
    samples = torch.stack(
        [F.grid_sample(m[None, None], grid[v][None, None], align_corners=False)[0, 0, 0] for v, m in enumerate(maps)]
    )
    exact = (samples >= threshold).sum(0)
    assert torch.all(counts >= exact)
    assert torch.all(counts[-500:] == 0)
    assert int(exact.sum()) > 1000
    # One blob pixel, at (row 4, column 6) of a 9 x 11 map: only points less than a pixel from its centre count.
    one = torch.zeros(1, 9, 11)
    one[0, 4, 6] = 1.0
    pixel = torch.tensor(rng.uniform(-2.0, 12.0, (N, 2)))  # (x, y) pixel coordinates, centres at integers
    norm = torch.stack([(pixel[:, 0] + 0.5) / 11, (pixel[:, 1] + 0.5) / 9], -1).float() * 2 - 1
    near = ((pixel[:, 0] - 6).abs() < 1) & ((pixel[:, 1] - 4).abs() < 1)
    single = SamplingGrid(grid=norm[None], seen=torch.ones(1, N, dtype=torch.bool))
    assert torch.equal(reach_counts(list(one), footprint_cells(single, [(9, 11)]), threshold) > 0, near)


def test_bilinear_split_over_threads_samples_as_one_batch():
    maps = torch.rand(3, 20, 30)
    grid = torch.rand(3 * 4096 + 7, 2) * 2.2 - 1.1
    alone = F.grid_sample(maps[None], grid[None, None], align_corners=False)[0, :, 0]
    threads = torch.get_num_threads()
    try:
        torch.set_num_threads(3)
        assert torch.equal(bilinear(maps, grid), alone)
    finally:
        torch.set_num_threads(threads)

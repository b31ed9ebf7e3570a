import numpy as np
import torch

from voxeltrack.camera import look_at, project
from voxeltrack.heatmaps import heatmap_size_for, render_keypoints
from voxeltrack.volume import Space, backproject, sampling_grid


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

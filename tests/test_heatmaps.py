import numpy as np
import pytest
import torch

from voxeltrack.camera import to_heatmap_pixels
from voxeltrack.heatmaps import (
    WINDOW_SIGMAS,
    heatmap_size_for,
    render_blobs,
    render_candidates,
    render_keypoints,
    render_points,
)

IMAGE = (1032, 776)
HEATMAP = (258, 194)


def _subpixel_peak(heatmap: torch.Tensor) -> np.ndarray:
    """(x, y) of the maximum, refined by a parabola through the log of the 3 x 3 neighbourhood (exact for a
    Gaussian)."""
    h = heatmap.numpy().astype(np.float64)
    y, x = np.unravel_index(np.argmax(h), h.shape)
    lx = np.log(h[y, x - 1 : x + 2])
    ly = np.log(h[y - 1 : y + 2, x])
    dx = 0.5 * (lx[0] - lx[2]) / (lx[0] - 2 * lx[1] + lx[2])
    dy = 0.5 * (ly[0] - ly[2]) / (ly[0] - 2 * ly[1] + ly[2])
    return np.array([x + dx, y + dy])


def test_heatmap_size_is_a_quarter_rounded_up():
    assert heatmap_size_for((1032, 776)) == (258, 194)
    assert heatmap_size_for((1920, 1080)) == (480, 270)
    assert heatmap_size_for((361, 289)) == (91, 73)


def test_keypoint_peak_lands_on_its_projection_to_subpixel_accuracy():
    pixel = np.array([400.3, 251.8])
    kp = np.array([[[*pixel, 0.8]]])  # (P=1, J=1, 3)
    heatmaps = render_keypoints(kp, image_size=IMAGE, heatmap_size=HEATMAP)
    expected = to_heatmap_pixels(pixel, IMAGE, HEATMAP)
    assert heatmaps.shape == (1, HEATMAP[1], HEATMAP[0])
    np.testing.assert_allclose(_subpixel_peak(heatmaps[0]), expected, atol=0.01)


def test_amplitude_equals_score_at_a_pixel_centre():
    pixels_h = torch.tensor([[[[100.0, 50.0], [10.0, 20.0]]]])  # (V=1, P=1, J=2, 2), on pixel centres
    scores = torch.tensor([[[0.7, 0.3]]])
    heatmaps = render_points(pixels_h, scores, heatmap_size=HEATMAP)
    assert heatmaps[0, 0, 50, 100] == pytest.approx(0.7)
    assert heatmaps[0, 1, 20, 10] == pytest.approx(0.3)
    assert heatmaps[0, 0].max() == pytest.approx(0.7)


def test_window_matches_a_dense_gaussian():
    u, v, sigma = 120.4, 80.7, 2.5
    heatmap = render_points(torch.tensor([[[[u, v]]]]), torch.tensor([[[1.0]]]), heatmap_size=HEATMAP, sigma=sigma)[
        0, 0
    ]
    ys, xs = torch.meshgrid(torch.arange(HEATMAP[1]), torch.arange(HEATMAP[0]), indexing="ij")
    dense = torch.exp(-((xs - u) ** 2 + (ys - v) ** 2) / (2 * sigma**2))
    # Inside the window they agree; outside it the dense Gaussian is below exp(-WINDOW_SIGMAS^2 / 2).
    assert torch.max(torch.abs(heatmap - dense)) <= np.exp(-(WINDOW_SIGMAS**2) / 2) + 1e-6
    inside = (torch.abs(xs - round(u)) <= 5) & (torch.abs(ys - round(v)) <= 5)
    assert torch.max(torch.abs(heatmap[inside] - dense[inside])) < 1e-5


def test_people_combine_by_max_not_sum():
    pixels_h = torch.tensor([[[[50.0, 50.0]], [[51.0, 50.0]]]])  # (V=1, P=2, J=1, 2), overlapping
    heatmaps = render_points(pixels_h, torch.tensor([[[0.6], [0.9]]]), heatmap_size=HEATMAP)
    assert heatmaps.max() == pytest.approx(0.9)
    assert heatmaps[0, 0, 50, 50] == pytest.approx(max(0.6, 0.9 * np.exp(-1 / 8)))


def test_a_ceiling_gives_the_stack_clamped_after():
    # Overlapping blobs above 1 and below it, in two channels: the blobs' cells cut to the ceiling before they
    # are merged make exactly the stack that clamping the merged one makes.
    rng = np.random.default_rng(3)
    pixels_h = torch.as_tensor(rng.uniform(20, 60, (40, 2)), dtype=torch.float32)
    scores = torch.as_tensor(rng.uniform(0.2, 3.0, 40), dtype=torch.float32)
    channels = torch.as_tensor(rng.integers(0, 2, 40))
    args = (pixels_h, scores, channels)
    kwargs = {"num_channels": 2, "heatmap_size": HEATMAP, "sigma": 3.0}
    cut = render_blobs(*args, **kwargs, ceiling=1.0)
    clamped = render_blobs(*args, **kwargs).clamp(0, 1)
    assert (cut > 0.5).sum() > 100 and (cut == 1).sum() > 10  # blobs above the ceiling, and below
    assert torch.equal(cut, clamped)
    with pytest.raises(ValueError, match="ceiling"):
        render_blobs(*args, **kwargs, ceiling=0.0)


def test_zero_score_and_nan_render_nothing():
    kp = np.array([[[100.0, 100.0, 0.0], [np.nan, np.nan, 1.0], [1e12, -1e12, 1.0]]])
    heatmaps = render_keypoints(kp, image_size=IMAGE, heatmap_size=HEATMAP)
    assert heatmaps.abs().sum() == 0


def test_blob_just_outside_the_heatmap_leaves_its_tail():
    heatmaps = render_points(torch.tensor([[[[-2.0, 40.0]]]]), torch.tensor([[[1.0]]]), heatmap_size=HEATMAP, sigma=2.0)
    assert heatmaps[0, 0, 40, 0] == pytest.approx(np.exp(-4 / 8), rel=1e-5)
    assert heatmaps[0, 0, :, 10:].max() == 0


def test_per_view_anisotropic_sigma_widens_only_that_axis():
    pixels_h = torch.tensor([[[[60.0, 60.0]]], [[[60.0, 60.0]]]])  # (V=2, P=1, J=1, 2)
    sigma = torch.tensor([[2.0, 2.0], [4.0, 2.0]])
    heatmaps = render_points(pixels_h, torch.ones(2, 1, 1), heatmap_size=HEATMAP, sigma=sigma)
    assert heatmaps[1, 0, 60, 64] == pytest.approx(np.exp(-16 / 32))
    assert heatmaps[1, 0, 64, 60] == pytest.approx(heatmaps[0, 0, 64, 60].item())


def test_candidates_render_every_peak_in_its_joint_channel():
    candidates = [
        np.array([[100.0, 100.0, 0.9], [600.0, 300.0, 0.5]]),
        np.zeros((0, 3)),
        np.array([[8, 8, 1.0]]),
    ]
    heatmaps = render_candidates(candidates, image_size=IMAGE, heatmap_size=HEATMAP)
    assert heatmaps.shape == (3, HEATMAP[1], HEATMAP[0])
    for x, y, s in candidates[0]:
        u, v = to_heatmap_pixels(np.array([x, y]), IMAGE, HEATMAP)
        assert heatmaps[0, round(v), round(u)] == pytest.approx(s, rel=0.05)
    assert heatmaps[1].max() == 0
    assert heatmaps[2].max() > 0.9


def test_bad_shapes_are_refused_with_the_expected_shape():
    with pytest.raises(ValueError, match=r"\(V, P, J, 2\)"):
        render_points(torch.zeros(3, 2), torch.zeros(3), heatmap_size=HEATMAP)
    with pytest.raises(ValueError, match="channels"):
        render_blobs(torch.zeros(1, 2), torch.ones(1), torch.tensor([4]), num_channels=2, heatmap_size=HEATMAP)
    with pytest.raises(ValueError, match="keypoints"):
        render_keypoints(np.zeros((15, 3)), image_size=IMAGE, heatmap_size=HEATMAP)

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from voxeltrack.bench.frontend import DEFAULT_LABELS, identity_auc, load_labels, roc_auc
from voxeltrack.camera import look_at
from voxeltrack.frontend2d.features import ColourAppearance, TfPoseAppearance, colour_histogram_map
from voxeltrack.frontend2d.frontend import sample_maps

from .conftest import PANOPTIC_DEMO


def _two_people(size=(320, 240)) -> np.ndarray:
    """Two 'people' on grey: red shirt over blue trousers at x = 80, green over yellow at x = 240."""
    image = np.full((size[1], size[0], 3), 128, np.uint8)
    for x, shirt, trousers in ((80, (0, 0, 220), (200, 40, 0)), (240, (0, 200, 0), (0, 220, 220))):
        image[60:120, x - 20 : x + 20] = shirt  # BGR
        image[120:200, x - 15 : x + 15] = trousers
    return image


def test_colour_maps_tile_the_image_and_are_unit_vectors_per_pixel():
    image = _two_people()
    maps = colour_histogram_map(image, ColourAppearance(stride=8))
    assert maps.shape == (128, 30, 40)
    norms = maps.norm(dim=0)
    assert torch.allclose(norms[norms > 0], torch.ones_like(norms[norms > 0]), atol=1e-5)


def test_colour_features_at_the_root_tell_two_differently_dressed_people_apart():
    image = _two_people()
    shifted = np.roll(_two_people(), 12, axis=1)  # the same two people, moved right
    config = ColourAppearance(stride=4)
    a = colour_histogram_map(image, config)
    b = colour_histogram_map(shifted, config)
    roots = torch.tensor([[80.0, 120.0], [240.0, 120.0]])  # the shirt/trouser boundary: the pelvis
    fa = sample_maps(a, roots, (320, 240))
    fb = sample_maps(b, roots + torch.tensor([12.0, 0.0]), (320, 240))
    similarity = fa @ fb.T  # (2, 2) cosine: rows people in image a, columns in image b
    assert float(similarity[0, 0]) > float(similarity[0, 1]) + 0.3
    assert float(similarity[1, 1]) > float(similarity[1, 0]) + 0.3


def test_appearance_maps_of_unequal_views_share_one_shape():
    cameras = [
        look_at(n, np.array([3000.0, 0, 1500]), np.zeros(3), focal=500.0, image_size=s)
        for n, s in (("a", (320, 240)), ("b", (160, 120)))
    ]
    images = [_two_people((320, 240)), _two_people((160, 120))]
    assert ColourAppearance().maps(images, cameras).shape == (2, 128, 15, 20)


def test_tfpose_appearance_needs_the_pose_pass_backbone():
    with pytest.raises(ValueError, match="TfPoseFrontEnd"):
        TfPoseAppearance().maps([_two_people()], [None])  # type: ignore[list-item]
    maps = TfPoseAppearance(channels=(0, 4)).maps([_two_people()], [None], backbone=[np.ones((8, 5, 6), np.float32)])  # type: ignore[list-item]
    assert maps.shape == (1, 4, 5, 6) and torch.allclose(maps.norm(dim=1), torch.ones(1, 5, 6))


def test_roc_auc_counts_ties_as_half_and_orders_correctly():
    assert roc_auc([0.9, 0.8], [0.1, 0.2]) == 1.0
    assert roc_auc([0.1], [0.9]) == 0.0
    assert roc_auc([0.5], [0.5]) == 0.5
    assert np.isnan(roc_auc([], [0.1]))


def test_identity_auc_is_perfect_for_features_that_are_the_identity():
    observations = [
        {"image": f"{v}/{f}", "frame": f, "id": person}
        for f in ("f0", "f1")
        for v in ("c0", "c1")
        for person in ("p", "q")
    ]
    features = np.array([[1.0, 0.0] if o["id"] == "p" else [0.0, 1.0] for o in observations])
    assert identity_auc(features, observations) == {"views": 1.0, "frames": 1.0, "all": 1.0, "fused": 1.0}


def test_identity_labels_name_existing_images_and_plausible_roots():
    doc = json.loads(Path(DEFAULT_LABELS).read_text())
    assert doc["format"] == "voxeltrack.identity-labels/1" and len(doc["identities"]) == 8
    for o in doc["observations"]:
        assert o["id"] in doc["identities"] and o["image"] == f"{o['camera']}/{o['camera']}_{o['frame']}.jpg"
        # in image coordinates the neck is above the root (image y grows downwards)
        assert o["neck_px"][1] < o["root_px"][1]
    assert len(load_labels(Path(DEFAULT_LABELS))) == sum(o["root_visible"] for o in doc["observations"])


def test_colour_features_separate_the_labelled_panoptic_people():
    if not (PANOPTIC_DEMO / "camera_parameters.json").is_file():
        pytest.skip("../shared/data/panoptic_demo is absent")
    labels = load_labels(Path(DEFAULT_LABELS))
    rows = []
    maps_of: dict[str, torch.Tensor] = {}
    for o in labels:
        if o["image"] not in maps_of:
            image = cv2.imread(str(PANOPTIC_DEMO / o["image"]))
            maps_of[o["image"]] = colour_histogram_map(image, ColourAppearance(stride=16))
        rows.append(sample_maps(maps_of[o["image"]], torch.tensor([o["root_px"]]), (1920, 1080))[0].numpy())
    auc = identity_auc(np.stack(rows), labels)
    assert auc["all"] > 0.8  # measured 0.885 (stride 16) and 0.904 (stride 8); chance is 0.5


def test_area_resize_takes_the_integer_path_only_where_the_image_divides():
    from voxeltrack.frontend2d.features import _area_resize

    rng = np.random.default_rng(0)
    ys, xs = np.mgrid[:1080, :1920]
    image = np.clip(np.stack([xs / 8, ys / 5, (xs + ys) / 12], -1) % 256 + rng.normal(0, 8, (1080, 1920, 3)), 0, 255)
    image = image.astype(np.uint8)
    direct = cv2.resize(image, (120, 68), interpolation=cv2.INTER_AREA).astype(int)
    assert np.abs(_area_resize(image, (120, 68)).astype(int) - direct).mean() < 0.5
    odd = np.ascontiguousarray(image[:1078, :1918])  # not divisible by 4: one plain area resize
    np.testing.assert_array_equal(
        _area_resize(odd, (120, 68)), cv2.resize(odd, (120, 68), interpolation=cv2.INTER_AREA)
    )

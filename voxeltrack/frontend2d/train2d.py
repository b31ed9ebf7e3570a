"""Training the 2D network on COCO-style keypoint data (paper section 5, implementation details).

COCO keypoint files (``person_keypoints_*.json``: images, and annotations with 17 keypoints as x, y, v)
are read as they are; COCO-17 becomes the paper's 15 joints by ``skeleton.convert_keypoints`` (neck = mean
of the shoulders) and the root channel follows the project's rule (max of the hip heatmaps). Each
annotated person is its own identity class. Augmentation: one random affine map per sample (rotation,
scaling, translation) and a horizontal flip that also swaps left and right joints (``skeleton.FLIP``).
Optimiser: Adam, learning rate 1e-4 dropped to 1e-5 for the last quarter of the steps (the paper's 20
epochs with a drop after 15).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import torch

from ..errors import VoxelTrackError
from ..heatmaps import render_keypoints
from ..skeleton import FLIP, ROOT, J, convert_keypoints
from .features import IMAGENET_MEAN, IMAGENET_STD
from .frontend import add_root_channel
from .losses import IdentityClassifier, heatmap_loss, identity_loss
from .network import Network2D, Network2DConfig, save_2d_network


@dataclass(frozen=True)
class Person:
    keypoints: np.ndarray  # (17, 3) COCO-17 x, y in image pixels, v (0 absent, 1 occluded, 2 visible)
    identity: int  # class index: one per annotation


@dataclass(frozen=True)
class CocoKeypoints:
    """A COCO keypoint annotation file and its image folder: images with their annotated people."""

    images: tuple[Path, ...]
    people: tuple[tuple[Person, ...], ...]
    num_identities: int


@dataclass(frozen=True)
class Augment:
    """Random affine augmentation: degrees, scale range, translation as a fraction of the input size."""

    flip: float = 0.5
    rotation: float = 30.0
    scale: tuple[float, float] = (0.75, 1.25)
    translation: float = 0.1


@dataclass(frozen=True)
class TrainResult:
    network: Network2D
    losses: list[dict[str, float]] = field(default_factory=list)  # per step: heatmap, identity, total


def load_coco_keypoints(annotations: str | Path, images: str | Path) -> CocoKeypoints:
    """People of a COCO keypoint file; crowd annotations and people without keypoints are left out."""
    annotations, images = Path(annotations), Path(images)
    try:
        data = json.loads(annotations.read_text())
        files = {int(im["id"]): images / im["file_name"] for im in data["images"]}
        grouped: dict[int, list[Person]] = {i: [] for i in files}
        identity = 0
        for ann in data["annotations"]:
            if ann.get("iscrowd", 0) or ann.get("num_keypoints", 1) == 0:
                continue
            keypoints = np.asarray(ann["keypoints"], dtype=np.float64).reshape(17, 3)
            grouped[int(ann["image_id"])].append(Person(keypoints, identity))
            identity += 1
    except FileNotFoundError:
        raise VoxelTrackError(annotations, "COCO keypoint annotations not found") from None
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as error:
        raise VoxelTrackError(annotations, f"not a COCO keypoint file ({type(error).__name__}: {error})") from None
    ids = [i for i in files if grouped[i]]
    if not ids:
        raise VoxelTrackError(annotations, "no image with annotated keypoints")
    return CocoKeypoints(tuple(files[i] for i in ids), tuple(tuple(grouped[i]) for i in ids), identity)


def random_affine(
    rng: np.random.Generator, image_size: tuple[int, int], input_size: tuple[int, int], augment: Augment | None
) -> tuple[np.ndarray, bool]:
    """(2, 3) map from image pixels to input pixels (whole image fitted, then augmented), and whether it flips.

    Pixel centres are integers on both sides, as ``cv2.warpAffine`` and ``camera.py`` have them.
    """
    (W, H), (w, h) = image_size, input_size
    fit = min(w / W, h / H)
    angle, scale, shift, flip = 0.0, 1.0, np.zeros(2), False
    if augment is not None:
        angle = rng.uniform(-augment.rotation, augment.rotation)
        scale = rng.uniform(*augment.scale)
        shift = rng.uniform(-augment.translation, augment.translation, 2) * (w, h)
        flip = bool(rng.random() < augment.flip)
    c, s = math.cos(math.radians(angle)) * fit * scale, math.sin(math.radians(angle)) * fit * scale
    A = np.array([[c, -s], [s, c]])
    if flip:
        A = np.diag([-1.0, 1.0]) @ A
    centre_in, centre_out = np.array([(W - 1) / 2, (H - 1) / 2]), np.array([(w - 1) / 2, (h - 1) / 2]) + shift
    return np.hstack([A, (centre_out - A @ centre_in)[:, None]]), flip


def make_sample(
    image: np.ndarray,
    people: tuple[Person, ...],
    *,
    input_size: tuple[int, int],
    rng: np.random.Generator,
    augment: Augment | None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """One training sample: (image (3, H, W) normalised RGB, heatmaps (15, H/4, W/4), roots (P, 2), ids (P,)).

    People whose hips are not both annotated have no pelvis to sample identity at; their id is -1.
    """
    w, h = input_size
    M, flip = random_affine(rng, (image.shape[1], image.shape[0]), input_size, augment)
    warped = cv2.warpAffine(image, M, (w, h), flags=cv2.INTER_LINEAR, borderValue=(124, 116, 104))
    rgb = torch.from_numpy(warped[..., ::-1].astype(np.float32) / 255.0).permute(2, 0, 1)
    rgb = (rgb - torch.tensor(IMAGENET_MEAN).view(3, 1, 1)) / torch.tensor(IMAGENET_STD).view(3, 1, 1)
    heatmap_size = (w // 4, h // 4)
    if not people:
        return rgb, torch.zeros(len(J), h // 4, w // 4), torch.zeros(0, 2), torch.zeros(0, dtype=torch.long)
    coco = np.stack([p.keypoints for p in people]).copy()  # (P, 17, 3)
    coco[..., 2] = coco[..., 2] > 0  # visibility flag -> score 1 / 0
    coco[..., :2] = coco[..., :2] @ M[:, :2].T + M[:, 2]
    joints = convert_keypoints(coco, "coco17")  # (P, 15, 3)
    if flip:  # mirrored image: the person's left side now shows where the right one was
        joints = joints[:, list(FLIP)]
    inside = (joints[..., 0] >= -0.5) & (joints[..., 0] <= w - 0.5) & (joints[..., 1] >= -0.5)
    inside &= joints[..., 1] <= h - 0.5
    joints[..., 2] *= inside
    heatmaps = add_root_channel(render_keypoints(joints, image_size=(w, h), heatmap_size=heatmap_size, sigma=2.0))
    roots = torch.from_numpy(joints[:, ROOT, :2]).float()
    ids = torch.tensor([p.identity for p in people], dtype=torch.long)
    ids[torch.from_numpy(joints[:, ROOT, 2] <= 0)] = -1
    return rgb, heatmaps.clamp_(0, 1), roots, ids


def train_2d(
    dataset_dir: str | Path,
    *,
    annotations: str = "annotations/person_keypoints_train2017.json",
    images: str = "train2017",
    out: str | Path | None = None,
    config: Network2DConfig | None = None,
    backbone_weights: str | Path | None = None,
    steps: int = 1000,
    batch_size: int = 8,
    lr: float = 1e-4,
    input_size: tuple[int, int] = (800, 608),
    augment: Augment | None = Augment(),
    identity_weight: float = 1.0,
    seed: int = 0,
    log: Callable[[int, dict[str, float]], None] | None = None,
) -> TrainResult:
    """Train ``Network2D`` on a COCO-style keypoint dataset; write the checkpoint to ``out`` when given.

    ``backbone_weights``: an ImageNet MobileNet-V2 state dict (``features.ensure_mobilenetv2_weights``) to
    start the backbone from. ``input_size`` (W, H) must be multiples of 32 (the paper's 800x608 by default).
    """
    if input_size[0] % 32 or input_size[1] % 32:
        raise ValueError(f"input_size must be multiples of 32, got {input_size}")
    root = Path(dataset_dir)
    data = load_coco_keypoints(root / annotations, root / images)
    rng = np.random.default_rng(seed)
    torch.manual_seed(seed)
    config = config or Network2DConfig()
    network = Network2D(config)
    if backbone_weights is not None:
        trunk = network.backbone
        trunk.load_state_dict(torch.load(backbone_weights, map_location="cpu", weights_only=True))
    classifier = IdentityClassifier(config.reid_dim, data.num_identities)
    optimizer = torch.optim.Adam([*network.parameters(), *classifier.parameters()], lr=lr)
    drop_at = math.ceil(0.75 * steps)
    result = TrainResult(network)
    network.train()
    for step in range(steps):
        if step == drop_at:
            for group in optimizer.param_groups:
                group["lr"] = lr / 10
        batch = [rng.integers(len(data.images)) for _ in range(batch_size)]
        samples = [_sample(data, int(i), input_size, rng, augment) for i in batch]
        losses = train_step(
            network, classifier, optimizer, samples, input_size=input_size, identity_weight=identity_weight
        )
        result.losses.append(losses)
        if log is not None:
            log(step, losses)
    network.eval()
    if out is not None:
        save_2d_network(out, network)
    return result


def train_step(
    network: Network2D,
    classifier: IdentityClassifier,
    optimizer: torch.optim.Optimizer,
    samples: list[tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]],
    *,
    input_size: tuple[int, int],
    identity_weight: float = 1.0,
) -> dict[str, float]:
    """One optimiser step on a list of ``make_sample`` outputs; returns the losses before the step."""
    images = torch.stack([s[0] for s in samples])  # (B, 3, H, W)
    targets = torch.stack([s[1] for s in samples])  # (B, 15, H/4, W/4)
    n = max(1, max(len(s[3]) for s in samples))
    roots = torch.zeros(len(samples), n, 2)
    ids = torch.full((len(samples), n), -1, dtype=torch.long)
    for b, (_, _, r, i) in enumerate(samples):
        roots[b, : len(i)] = r
        ids[b, : len(i)] = i
    heatmaps, reid = network(images)
    loss_heatmap = heatmap_loss(heatmaps, targets)
    loss_identity = identity_loss(reid, roots, ids, classifier, image_size=input_size)
    total = loss_heatmap + identity_weight * loss_identity
    optimizer.zero_grad()
    total.backward()
    optimizer.step()
    return {
        "heatmap": float(loss_heatmap.detach()),
        "identity": float(loss_identity.detach()),
        "total": float(total.detach()),
    }


def _sample(
    data: CocoKeypoints,
    index: int,
    input_size: tuple[int, int],
    rng: np.random.Generator,
    augment: Augment | None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    path = data.images[index]
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise VoxelTrackError(path, "cannot read this image")
    return make_sample(image, data.people[index], input_size=input_size, rng=rng, augment=augment)

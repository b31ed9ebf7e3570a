"""``FrontEnd`` over the project's own 2D network (``network.Network2D``) loaded from a checkpoint.

The network's outputs tile its input, and the input is the whole image resized (aspect kept, sides
multiples of 32, no padding), so both maps tile the full image; they are resampled to the common heatmap
shape of the frame's views (``frontend.heatmap_size``). Heatmaps are clamped to [0, 1] (the network is
trained with L2, without a sigmoid) and get the root rule; Re-ID maps are L2-normalised per pixel.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np
import torch
import torch.nn.functional as F

from ..camera import Camera
from .features import IMAGENET_MEAN, IMAGENET_STD
from .frontend import FrontEndOutput, add_root_channel, check_views, heatmap_size, resample_maps
from .network import Network2D, load_2d_network


class Network2DFrontEnd:
    """Options: ``short_side`` of the network input (608: the paper's 800x608 for 4:3), ``threads``."""

    def __init__(self, network: Network2D | str | Path, *, short_side: int = 608, threads: int = 2) -> None:
        self.network = network if isinstance(network, Network2D) else load_2d_network(network)
        self.network.eval()
        self.short_side = short_side
        self.threads = threads

    def process(self, images: Sequence[np.ndarray], cameras: Sequence[Camera]) -> FrontEndOutput:
        check_views(images, cameras)
        torch.set_num_threads(self.threads)
        size = heatmap_size([c.image_size for c in cameras])
        heatmaps, features = [], []
        for image in images:
            H, W = image.shape[:2]
            scale = self.short_side / min(W, H)
            w_in, h_in = max(32, 32 * round(W * scale / 32)), max(32, 32 * round(H * scale / 32))
            rgb = cv2.resize(image, (w_in, h_in), interpolation=cv2.INTER_AREA)[..., ::-1].astype(np.float32)
            x = torch.from_numpy(np.ascontiguousarray(rgb / 255.0)).permute(2, 0, 1)
            x = (x - torch.tensor(IMAGENET_MEAN).view(3, 1, 1)) / torch.tensor(IMAGENET_STD).view(3, 1, 1)
            with torch.inference_mode():
                heatmap, reid = self.network(x[None])
            heatmaps.append(resample_maps(heatmap[0], size).clamp_(0.0, 1.0))
            features.append(F.normalize(resample_maps(reid[0], size), dim=0))
        return FrontEndOutput(heatmaps=add_root_channel(torch.stack(heatmaps)), features=torch.stack(features))

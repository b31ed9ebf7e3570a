"""The 3D networks' weights file, read for inference: JEN, ARN and their configs in one ``torch.save`` blob.

``training.train.save_weights`` writes it (keys ``jen``, ``arn``, ``jen_config``, ``arn_config``,
``estimator_config``, ``train_config``, ``info``); reading it needs only the networks, so the pipeline, the
CLI and the tests load weights from here without importing the trainer.
"""

from __future__ import annotations

from pathlib import Path

import torch

from .arn import ARN, ARNConfig
from .jen import JEN, JENConfig
from .paths import DEFAULT_WEIGHTS, WEIGHTS_DIR


def resolution_jen_path(root_voxel_mm: float) -> Path:
    """Where a JEN trained for another root-volume voxel size ships (``voxeltrack train --jen-only``)."""
    return WEIGHTS_DIR / f"jen_{root_voxel_mm:.3g}mm.pt"


def load_weights(path: Path | None = None) -> tuple[JEN, ARN, dict]:
    """The shipped default models, or those in ``path``."""
    path = path or DEFAULT_WEIGHTS
    if not Path(path).is_file():
        raise FileNotFoundError(f"{path}: no such weights file (train with `voxeltrack train`)")
    blob = torch.load(path, map_location="cpu", weights_only=False)
    jcfg = blob["jen_config"]
    jen = JEN(JENConfig(**{**jcfg, "dilations": tuple(jcfg["dilations"])}))
    jen.load_state_dict(blob["jen"])
    arn = ARN(ARNConfig(**blob["arn_config"]))
    arn.load_state_dict(blob["arn"])
    return jen.eval(), arn.eval(), blob

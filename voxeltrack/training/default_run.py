"""``voxeltrack train``: the exact recipe of the shipped 3D weights (see docs/training.md)."""

from __future__ import annotations

import math
import sys
from dataclasses import replace
from pathlib import Path

import torch

from ..checkpoint import load_weights
from ..estimate import EstimatorConfig
from ..paths import default_shared
from .synthetic import real_rigs, real_space
from .train import TrainConfig, TrainState, save_weights, train

# Real rigs the shipped weights saw; every other rig (random ones from held-out seeds, the pizza demo rig) is
# held out for evaluation.
TRAIN_RIGS = ("shelf", "campus", "panoptic")


def train_default(
    *,
    out: Path,
    steps: int = 3000,
    shared: Path | None = None,
    seed: int = 0,
    resume: Path | None = None,
    lr: float = 1e-3,
    lr_final: float = 1e-4,
    root_voxel_mm: float | None = None,
    jen_only: bool = False,
) -> Path:
    """Train from scratch, or continue from the networks in ``resume`` (new optimiser and schedule).

    ``root_voxel_mm`` trains JEN for a root volume of that voxel size (default: the estimator's 200 mm);
    ``jen_only`` leaves ARN as it is (the networks are independent in training, see ``train.py``).
    """
    torch.set_num_threads(2)
    shared = shared or default_shared()
    rigs = {name: (cams, real_space(name)) for name, cams in real_rigs(shared).items() if name in TRAIN_RIGS}
    print(f"training on real rigs {sorted(rigs) or 'none'} and random rigs, {steps} steps", file=sys.stderr)
    estimator = EstimatorConfig() if root_voxel_mm is None else EstimatorConfig(root_voxel_mm=root_voxel_mm)
    cfg = TrainConfig(steps=steps, seed=seed, lr=lr, lr_final=lr_final, estimator=estimator)
    if jen_only:
        cfg = replace(cfg, arn_people=0)  # no ARN step (train.py)
    jen = arn = None
    if resume is not None:
        jen, arn, _ = load_weights(resume)

    def report(state: TrainState) -> None:
        if state.step % 50 == 0 or state.step == steps:
            fine = "" if math.isnan(state.arn_fine_mm) else f" fine {state.arn_fine_mm:.1f} mm"
            arn = "" if jen_only else f"  ARN error coarse {state.arn_coarse_mm:.1f} mm{fine}"
            print(
                f"step {state.step}/{steps}  JEN loss {state.jen_loss:.4f}{arn}  ({state.seconds:.0f} s)",
                file=sys.stderr,
                flush=True,
            )

    jen, arn = train(rigs, cfg, jen=jen, arn=arn, progress=report)
    info = {
        "real_rigs": sorted(rigs),
        "steps": steps,
        "seed": seed,
        "resumed_from": str(resume) if resume else None,
        "root_voxel_mm": estimator.root_voxel_mm,
        "jen_only": jen_only,
    }
    save_weights(out, jen, arn, cfg, info)
    return out

"""Which dtype the networks run in on this CPU.

bfloat16 where the CPU has bfloat16 matrix units (Intel AMX): there the 3D networks' and tf-pose's
convolutions run 2.4-3x faster than in float32 (docs/method.md, docs/frontend2d.md). Elsewhere bfloat16 is
emulated and slower, so float32. Geometry, sampling and soft-argmax always stay float32. The 3D stage uses
"auto" by default; tf-pose runs bfloat16 only when asked (``TfPoseFrontEnd(engine="torch")``).
"""

from __future__ import annotations

from typing import Literal

import torch

Precision = Literal["auto", "float32", "bfloat16"]


def compute_dtype(precision: Precision | str) -> torch.dtype:
    """The dtype networks run in for ``precision``: "auto" is bfloat16 with AMX, else float32."""
    if precision == "auto":
        # A private probe, so guarded: without it, float32 is the safe answer.
        probe = getattr(torch.cpu, "_is_amx_tile_supported", None)
        return torch.bfloat16 if probe is not None and probe() else torch.float32
    if precision not in ("float32", "bfloat16"):
        raise ValueError(f"precision must be 'auto', 'float32' or 'bfloat16', got {precision!r}")
    return torch.float32 if precision == "float32" else torch.bfloat16

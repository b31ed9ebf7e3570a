"""Spikes taken out of each track: a joint that leaves its track for a frame or two and comes back.

The continuity stage (``continuity.py``) looks back only: when a joint jumps it cannot tell a wrong frame from a
real change, so it holds only joints this frame settles weakly, and a jump the views outvote it on passes. Once
the frames after are known, the two are told apart: a real motion stays where it went, a spike returns. In close
groups the spikes are a neighbour's limb taken for a frame or two (on ``voxeltrack bench groups``, ungrouped seed
0, after continuity: 9.3% of joints over 100 mm, most of them for one or two frames), and each one is two
per-joint identity switches.

Per tracked pose and joint, over the track's frames within ``half_window`` of the frame (the frame included): a
joint further than ``jump_mm`` from the per-coordinate median of the window takes that median. The median of a
window is its middle sample wherever each coordinate moves one way through it (walking, a kick, a fall: any motion
that does not turn back within the window), so only what turns back (a spike of up to ``half_window`` frames) is
moved, and a joint within ``jump_mm`` of it (the detector's noise, small motions) is never touched. The window
spans at most ``max_half_window_s`` each side, so that at a low frame rate a limb that swings and comes back
(a wave, a step) is not taken for a spike: 2 frames at 25 fps, 1 at 7.5 fps, none below 4 fps. It needs
frames on both sides: at a track's ends, or with fewer than three frames, nothing moves. The mid-hip is put back
between the hips after (``skeleton.py``'s root). Distances in world mm, windows in frames.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from .skeleton import ROOT, J


@dataclass(frozen=True)
class DespikeConfig:
    """Settings of the spike filter (module doc). A record is handed on ``half_window`` frames after its frame."""

    enabled: bool = True
    half_window: int = 2  # frames each side: spikes of up to this many frames are taken out
    max_half_window_s: float = 0.25  # ... and at most this long each side
    jump_mm: float = 100.0  # a joint further than this from its window's median is a spike

    def __post_init__(self) -> None:
        if self.half_window < 1:
            raise ValueError(f"half_window must be >= 1, got {self.half_window}")
        if self.jump_mm <= 0:
            raise ValueError(f"jump_mm must be > 0, got {self.jump_mm}")

    def at_frame_rate(self, frame_rate: float) -> DespikeConfig:
        """The settings for a session at ``frame_rate`` (frames/s): the half window cut to ``max_half_window_s``,
        the filter off where not one frame fits."""
        frames = min(self.half_window, int(self.max_half_window_s * frame_rate + 1e-9))
        return replace(self, half_window=max(frames, 1), enabled=self.enabled and frames >= 1)


def despike(
    joints: np.ndarray, before: Sequence[np.ndarray], after: Sequence[np.ndarray], config: DespikeConfig
) -> np.ndarray:
    """One pose's ``joints`` (J, 3) against its track's joints (J, 3) in the window's frames before and after it
    -> (J,) which joints are spikes; ``joints`` is corrected in place. A joint NaN in any frame of the window is
    left as it is."""
    spikes = np.zeros(len(joints), bool)
    if not len(before) or not len(after):
        return spikes
    median = np.median(np.stack([*before, joints, *after]), axis=0)  # (J, 3)
    with np.errstate(invalid="ignore"):
        spikes = np.linalg.norm(joints - median, axis=-1) > config.jump_mm  # NaN: False
    joints[spikes] = median[spikes]
    if spikes[[J["l_hip"], J["r_hip"]]].any():
        joints[ROOT] = 0.5 * (joints[J["l_hip"]] + joints[J["r_hip"]])
    return spikes

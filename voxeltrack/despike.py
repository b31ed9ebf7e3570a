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
frames on both sides: at a track's ends, or with fewer than three frames, nothing moves. A joint at most
``weak_views`` views place in its frame (``estimate.Estimate.support``) is read over ``weak_half_window`` frames
each side instead, so that a neighbour's limb it holds for three or four frames comes out too: few views are
weak evidence of a motion, and in close groups those views are often the neighbour's. The price: such a joint's
real motion that turns back within four frames (at 25 fps, 0.16 s) is flattened. The mid-hip is put back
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
    # ... and this many for a joint at most ``weak_views`` views place in its frame (``estimate.Estimate.support``)
    weak_half_window: int = 4
    weak_views: int = 2
    max_half_window_s: float = 0.25  # ... and at most this long each side
    jump_mm: float = 100.0  # a joint further than this from its window's median is a spike

    def __post_init__(self) -> None:
        if not 1 <= self.half_window <= self.weak_half_window:
            raise ValueError(
                f"need 1 <= half_window <= weak_half_window, got {self.half_window} and {self.weak_half_window}"
            )
        if self.jump_mm <= 0:
            raise ValueError(f"jump_mm must be > 0, got {self.jump_mm}")

    def at_frame_rate(self, frame_rate: float) -> DespikeConfig:
        """The settings for a session at ``frame_rate`` (frames/s): the half window cut to ``max_half_window_s``,
        the filter off where not one frame fits."""
        frames = int(self.max_half_window_s * frame_rate + 1e-9)
        return replace(
            self,
            half_window=max(min(self.half_window, frames), 1),
            weak_half_window=max(min(self.weak_half_window, frames), 1),
            enabled=self.enabled and frames >= 1,
        )

    @property
    def window(self) -> int:
        """Frames each side the filter reads."""
        return self.weak_half_window


def despike(
    joints: np.ndarray,
    before: Sequence[np.ndarray],
    after: Sequence[np.ndarray],
    config: DespikeConfig,
    weak: np.ndarray | None = None,
) -> np.ndarray:
    """One pose's ``joints`` (J, 3) against its track's joints (J, 3) in the frames before and after it, up to
    ``config.window`` each side, in time order -> (J,) which joints are spikes; ``joints`` is corrected in place.
    ``weak`` (J,) bool: the joints read over ``weak_half_window`` frames (few views place them in this frame),
    the rest over ``half_window``. A joint NaN in any frame of its window is left as it is."""
    spikes = np.zeros(len(joints), bool)
    if not len(before) or not len(after):
        return spikes
    median = _median(joints, before, after, config.half_window)
    if weak is not None and weak.any() and config.weak_half_window > config.half_window:
        # A joint one or two views place in this frame is weak evidence of a real motion against its track: a
        # neighbour's limb it sits on for three or four frames is taken out too (bench groups, grouped seed 0:
        # a knee on the next person's knee for four frames, two of its views taking the neighbour's, two
        # identity switches).
        median[weak] = _median(joints, before, after, config.weak_half_window)[weak]
    with np.errstate(invalid="ignore"):
        spikes = np.linalg.norm(joints - median, axis=-1) > config.jump_mm  # NaN: False
    joints[spikes] = median[spikes]
    if spikes[[J["l_hip"], J["r_hip"]]].any():
        joints[ROOT] = 0.5 * (joints[J["l_hip"]] + joints[J["r_hip"]])
    return spikes


def _median(joints: np.ndarray, before: Sequence[np.ndarray], after: Sequence[np.ndarray], half: int) -> np.ndarray:
    """(J, 3) per coordinate, the median of ``joints`` and the ``half`` nearest frames each side."""
    return np.median(np.stack([*before[max(len(before) - half, 0) :], joints, *after[:half]]), axis=0)

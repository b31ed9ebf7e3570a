"""An optional low-pass filter over each track's joints, for exports (``voxeltrack export --smooth HZ``).

The run's tracks.json stays as the estimator and the spike filter left it (``despike.py``): the raw output is
always there, and the filter runs only where an export asks for it, after the edit journal's corrections, so that
it never smooths across an identity an analyst has since fixed.

Per track and joint coordinate, over each run of consecutive frames the track holds the joint in: a zero-phase
Butterworth low-pass (forward and backward, so it adds no lag), as biomechanics pipelines filter marker data
(Pose2Sim's default: 6 Hz). Run forward and backward, a filter doubles its order and squares its response, so
the design is half the stated ``order``, and ``cutoff_hz`` is where the combined response falls to a half
(-6 dB). A run of fewer than ``min_frames`` frames (a track's stub, a joint between gaps) is left as it is: the
filter has nothing to average it over. The ends of a run are padded by odd reflection, scipy's default.
Distances in world mm, rates in frames per second.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy.signal import butter, sosfiltfilt

from .tracks import FrameTracks, Tracks


@dataclass(frozen=True)
class SmoothConfig:
    """Settings of the low-pass filter (module doc)."""

    cutoff_hz: float = 6.0
    order: int = 4  # of the forward-backward filter as a whole: even
    min_frames: int = 3

    def __post_init__(self) -> None:
        if self.cutoff_hz <= 0:
            raise ValueError(f"the cut-off must be > 0 Hz, got {self.cutoff_hz}")
        if self.order < 2 or self.order % 2:
            raise ValueError(f"the order must be even and >= 2, got {self.order}")


def smooth_tracks(tracks: Tracks, frame_rate: float, config: SmoothConfig) -> Tracks:
    """``tracks`` with every track's joints low-passed at ``config.cutoff_hz`` (module doc); ids, scores and the
    frames' order unchanged. Raises ValueError where the cut-off is not under the Nyquist rate of ``frame_rate``."""
    if not config.cutoff_hz < 0.5 * frame_rate:
        raise ValueError(
            f"the cut-off {config.cutoff_hz:g} Hz must be under half the frame rate ({frame_rate:g} frames/s)"
        )
    sos = butter(config.order // 2, config.cutoff_hz, fs=frame_rate, output="sos")
    frames = np.array([ft.frame for ft in tracks.frames])
    joints = [ft.joints.copy() for ft in tracks.frames]
    for track in np.unique(np.concatenate([ft.ids for ft in tracks.frames] or [np.zeros(0, np.int64)])):
        at = [(i, int(np.flatnonzero(ft.ids == track)[0])) for i, ft in enumerate(tracks.frames) if track in ft.ids]
        series = np.stack([joints[i][p] for i, p in at])  # (T, J, 3)
        index = frames[[i for i, _ in at]]
        _smooth_series(series, index, sos, config.min_frames)
        for (i, p), pose in zip(at, series, strict=True):
            joints[i][p] = pose
    return replace(
        tracks,
        frames=tuple(FrameTracks(ft.frame, ft.ids, ft.scores, j) for ft, j in zip(tracks.frames, joints, strict=True)),
    )


def _smooth_series(series: np.ndarray, frames: np.ndarray, sos: np.ndarray, min_frames: int) -> None:
    """One track's joints (T, J, 3) at ``frames`` (T,), filtered in place run by run: a gap in the frames or a
    joint not finite ends a run."""
    finite = np.isfinite(series).all(-1)  # (T, J)
    step = np.diff(frames) == 1  # (T - 1,)
    for j in range(series.shape[1]):
        # Runs: maximal stretches of consecutive frames where the joint is finite.
        ok = finite[:, j]
        breaks = np.flatnonzero(~(ok[1:] & ok[:-1] & step)) + 1
        for run in np.split(np.arange(len(frames)), breaks):
            run = run[ok[run]]
            if len(run) < min_frames:
                continue
            pad = min(3 * (2 * len(sos) + 1), len(run) - 1)
            series[run, j] = sosfiltfilt(sos, series[run, j], axis=0, padlen=pad)

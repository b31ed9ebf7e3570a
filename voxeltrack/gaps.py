"""Short gaps in a track filled: a person the estimate missed for a few frames between two frames of one track.

A departure from the paper, after tracking and the spike filter, on the tracks that go to tracks.json. In close
groups the 3D stage loses a person now and then for a frame or a few (the neighbour's pose took the root peak, or
the candidates in too few views), and the tracker takes them up again under the same id once they are back. On
``voxeltrack bench groups`` (the sixth December 24 stop), 15 of ungrouped seed 0's 20 missed person-frames and
all 6 of grouped seed 0's were such gaps, of 1 to 5 frames, each a miss for every joint (per-joint MOTA) and a
frame without the person (PCP3D). Over a fifth of a second a person moves little and smoothly, so the gap takes
the straight line between the track's joints on either side, and the lower of the two scores.

Only tracks.json gets the filled poses: the results store keeps what each frame's estimate found, so the app
shows a filled person without a record row (no boxes, no Re-ID weights), and the run's ``meta.json`` names the
setting. Gaps longer than ``max_gap_s`` are left: the person may have left and come back, and a straight line
over a longer gap is no longer a person's path.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .tracks import FrameTracks, Tracks


@dataclass(frozen=True)
class GapConfig:
    """Gaps of at most ``max_gap_s`` seconds (5 frames at 25 fps, 1 at 7.5) are filled; 0 turns it off."""

    max_gap_s: float = 0.2

    def __post_init__(self) -> None:
        if self.max_gap_s < 0:
            raise ValueError(f"max_gap_s must be >= 0, got {self.max_gap_s}")

    def frames(self, frame_rate: float) -> int:
        """The longest gap filled, in frames, at ``frame_rate`` (frames/s)."""
        return int(self.max_gap_s * frame_rate + 1e-9)


def fill_gaps(tracks: Tracks, frame_rate: float, config: GapConfig | None = None) -> Tracks:
    """``tracks`` with each track's gaps of at most ``config.frames(frame_rate)`` frames filled by joints
    interpolated linearly between the frames either side (world mm), scored the lower of their two scores.
    Only frames ``tracks`` holds are filled (tracks.json holds every frame of the session)."""
    longest = (config or GapConfig()).frames(frame_rate)
    if longest < 1 or not len(tracks):
        return tracks
    position = {int(f): i for i, f in enumerate(tracks.frame_numbers)}
    added: dict[int, list[tuple[int, float, np.ndarray]]] = {}
    for track in tracks.ids.tolist():
        frames, joints, scores = tracks.trajectory(track)
        step = np.diff(frames)
        for k in np.flatnonzero((step > 1) & (step <= longest + 1)).tolist():
            a, b = int(frames[k]), int(frames[k + 1])
            for f in range(a + 1, b):
                if f not in position:
                    continue
                w = (f - a) / (b - a)
                pose = (1.0 - w) * joints[k] + w * joints[k + 1]
                added.setdefault(position[f], []).append((track, min(scores[k], scores[k + 1]), pose))
    changed = {}
    for i, people in added.items():
        ft = tracks.frames[i]
        changed[i] = FrameTracks(
            ft.frame,
            np.r_[ft.ids, [p[0] for p in people]],
            np.r_[ft.scores, [p[1] for p in people]],
            np.concatenate([ft.joints, np.stack([p[2] for p in people])]),
        )
    return tracks.replace_frames(changed)

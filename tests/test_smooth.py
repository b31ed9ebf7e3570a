"""The export's optional low-pass filter over each track's joints (``smooth.py``)."""

import json
import subprocess
import sys

import numpy as np
import pytest

from voxeltrack.demo import write_synthetic_session
from voxeltrack.skeleton import NUM_JOINTS
from voxeltrack.smooth import SmoothConfig, smooth_tracks
from voxeltrack.tracks import FrameTracks, Tracks, read_tracks

RATE = 50.0


def _tracks(series: dict[int, np.ndarray], frames: dict[int, np.ndarray]) -> Tracks:
    """Tracks of ``series[id]`` (T, J, 3) at ``frames[id]`` (T,)."""
    every = sorted({int(f) for fs in frames.values() for f in fs})
    out = []
    for f in every:
        ids = [i for i in series if f in frames[i]]
        joints = [series[i][list(frames[i]).index(f)] for i in ids]
        out.append(
            FrameTracks(f, np.array(ids, int), np.full(len(ids), 0.9), np.array(joints).reshape(-1, NUM_JOINTS, 3))
        )
    return Tracks(tuple(out))


def _of(tracks: Tracks, track: int) -> np.ndarray:
    return np.stack([ft.joints[ft.ids == track][0] for ft in tracks.frames if track in ft.ids])


def test_the_filter_takes_out_jitter_and_keeps_the_motion():
    # A person walking at 1.5 m/s and swinging an arm at 1 Hz, seen with 15 mm of noise per coordinate: the
    # filtered joints lie nearer the true ones, and the true motion itself passes (a 6 Hz cut-off at 50 fps).
    rng = np.random.default_rng(0)
    t = np.arange(100) / RATE
    true = np.zeros((100, NUM_JOINTS, 3))
    true[..., 0] = 1500.0 * t[:, None]
    true[..., 2] = 1000.0 + 300.0 * np.sin(2 * np.pi * t)[:, None] * np.linspace(0, 1, NUM_JOINTS)
    noisy = true + rng.normal(0.0, 15.0, true.shape)
    cfg = SmoothConfig(6.0)
    smoothed = _of(smooth_tracks(_tracks({1: noisy}, {1: np.arange(100)}), RATE, cfg), 1)
    raw_error = np.linalg.norm(noisy - true, axis=-1).mean()
    error = np.linalg.norm(smoothed - true, axis=-1).mean()
    assert error < 0.6 * raw_error
    clean = _of(smooth_tracks(_tracks({1: true}, {1: np.arange(100)}), RATE, cfg), 1)
    assert np.abs(clean - true)[5:-5].max() < 2.0  # away from the run's ends, where the padding guesses


def test_each_run_and_each_track_is_filtered_on_its_own():
    # Track 1 has a gap (frames 30-39) across which it jumps 2 m; track 2 stands still beside it. Neither the
    # jump nor the neighbour bleeds into a run: a run of constant joints stays exactly where it is.
    still = np.full((60, NUM_JOINTS, 3), 500.0)
    jumped = np.concatenate([np.zeros((30, NUM_JOINTS, 3)), np.full((20, NUM_JOINTS, 3), 2000.0)])
    tracks = _tracks({1: jumped, 2: still}, {1: np.r_[0:30, 40:60], 2: np.arange(60)})
    out = smooth_tracks(tracks, RATE, SmoothConfig(6.0))
    assert np.allclose(_of(out, 1)[:30], 0.0, atol=1e-6) and np.allclose(_of(out, 1)[30:], 2000.0)
    assert np.allclose(_of(out, 2), 500.0)
    assert [ft.ids.tolist() for ft in out.frames] == [ft.ids.tolist() for ft in tracks.frames]
    assert [ft.scores.tolist() for ft in out.frames] == [ft.scores.tolist() for ft in tracks.frames]


def test_a_run_too_short_to_filter_and_a_joint_not_finite_are_left_as_they_are():
    rng = np.random.default_rng(1)
    series = rng.normal(0.0, 50.0, (12, NUM_JOINTS, 3))
    series[6, 3] = np.nan  # joint 3 splits into runs of 6 and 5 frames; frames 0-1 alone below
    tracks = _tracks({1: series}, {1: np.r_[0:2, 4:14]})
    out = _of(smooth_tracks(tracks, RATE, SmoothConfig(6.0)), 1)
    assert np.array_equal(out[:2], series[:2])  # two frames: too short
    assert np.isnan(out[6, 3]).all() and not np.allclose(out[2:6, 3], series[2:6, 3])
    assert not np.allclose(out[2:], series[2:])


@pytest.mark.parametrize("cutoff", [25.0, 40.0])
def test_a_cut_off_at_or_over_the_nyquist_rate_is_refused(cutoff):
    tracks = _tracks({1: np.zeros((10, NUM_JOINTS, 3))}, {1: np.arange(10)})
    with pytest.raises(ValueError, match="half the frame rate"):
        smooth_tracks(tracks, RATE, SmoothConfig(cutoff))


def test_export_smooths_the_tracks_and_leaves_the_runs_own_raw(tmp_path):
    session = write_synthetic_session(tmp_path / "demo", num_frames=12, num_people=2, seed=4)

    def cli(*args: str) -> subprocess.CompletedProcess:
        command = [sys.executable, "-m", "voxeltrack.cli", *args]
        return subprocess.run(command, capture_output=True, text=True, timeout=300)

    assert cli("run", str(session)).returncode == 0
    raw_bytes = (session / "results" / "tracks.json").read_bytes()
    rate = json.loads((session / "session.json").read_text()).get("frame_rate", 25.0)
    out = tmp_path / "smooth.json"
    done = cli("export", str(session), "--out", str(out), "--smooth", str(0.2 * rate))
    assert done.returncode == 0, done.stderr
    raw, smoothed = read_tracks(session / "results" / "tracks.json"), read_tracks(out)
    assert (session / "results" / "tracks.json").read_bytes() == raw_bytes
    assert [ft.ids.tolist() for ft in smoothed.frames] == [ft.ids.tolist() for ft in raw.frames]
    pairs = zip(raw.frames, smoothed.frames, strict=True)
    moved = np.concatenate([np.abs(a.joints - b.joints).ravel() for a, b in pairs])
    assert moved.max() > 0.1
    bad = cli("export", str(session), "--out", str(tmp_path / "bad.json"), "--smooth", str(rate))
    lines = [line for line in bad.stderr.splitlines() if line.startswith("voxeltrack:")]
    assert bad.returncode != 0 and len(lines) == 1 and "--smooth" in lines[0], bad.stderr
    assert not (tmp_path / "bad.json").exists()

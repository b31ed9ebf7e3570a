"""How well the review queue points at errors: injected ones of known kinds and frames, and the tracker's own.

Each sequence (``sequences.make_sequence``: 10 people crossing, meeting, leaving and coming back, seen by a low
camera ring) is tracked by the pipeline's tracker with every cue (Re-ID features sampled from the rendered
feature maps, fused with the occlusion weights, plus location). On top of that output the benchmark injects,
one at a time and apart in time, identity swaps between close people (``swap`` from a frame), fragments (a
track cut, a gap, the rest under a new id), ghosts and duplicates (a short weak track beside someone), and
one-frame glitches (a pose moved, mirrored or with a stretched limb), then builds the queue:

- recall: an injected error is found when a flag of a matching kind names its tracks within ``WINDOW`` frames
  of where it happens;
- flags per minute of footage on the uninjected output, per kind (the pipeline's own errors included);
- the tracker's own identity switches (from the sequence's truth), on the full tracker and on a weakened one
  (location only), and how many the queue flags within ``WINDOW`` frames;
- the queue's cost per frame.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass, replace

import numpy as np
import torch

from .. import edits
from ..appearance import sample_features
from ..occlusion import occlusion
from ..review import KINDS, Flag, ReviewConfig, build_queue, link_risks, space_bounds
from ..skeleton import BONES, FLIP, ROOT
from ..tracking import Links, Tracker, TrackerConfig, backfill_ids
from ..tracks import NO_TRACK, FrameTracks, Tracks
from ..training.sequences import SequenceConfig, TrackingSequence, make_sequence, render_feature_maps

WINDOW = 5  # frames: how near an error a flag must be to count
INJECTED = ("identity", "fragment", "ghost", "glitch")
# Which flag kinds find which injected error.
FINDS = {
    "identity": ("identity",),
    "fragment": ("fragment",),
    "ghost": ("ghost", "duplicate"),
    "glitch": ("anomaly", "identity", "duplicate"),
}
# Weakened: location alone, a wide gate, and a fifth of the frames kept (people move ~300 mm between frames).
WEAK = TrackerConfig(use_appearance=False, use_occlusion=False, gate_mm=2500.0)
WEAK_FPS = 3.0


@dataclass(frozen=True)
class Tracked:
    """A tracker's output on a sequence: the tracks, each frame's linking decision, and for each track id and
    frame the true person (-1 for a ghost pose)."""

    tracks: Tracks
    linking: tuple[dict, ...]
    person: dict[tuple[int, int], int]


def track(sequence: TrackingSequence, config: TrackerConfig) -> Tracked:
    tracker = Tracker(config)
    by_frame: dict[int, Links] = {}
    for t in range(sequence.num_frames):
        poses = sequence.detections[t]
        view_features = occ = None
        if config.use_appearance:
            maps = render_feature_maps(sequence, t)
            view_features = sample_features(maps, sequence.cameras, poses.joints[:, ROOT])
            occ = occlusion(poses, sequence.cameras) if config.use_occlusion else None
        links = tracker.update(t, poses, view_features=view_features, occlusion=occ)
        # A tentative track's poses get its id once it is confirmed, as ``voxeltrack run`` records them.
        for frame, ids in backfill_ids({f: by_frame[f].ids for _, f, _ in links.backfill}, links).items():
            by_frame[frame] = replace(by_frame[frame], ids=ids)
        by_frame[t] = links
    frames, linking, person = [], [], {}
    for t, links in by_frame.items():
        poses, keep = sequence.detections[t], links.ids != NO_TRACK
        frames.append(FrameTracks(t, links.ids[keep], poses.scores[keep], poses.joints[keep]))
        linking.append(links.to_json())
        for i, p in zip(links.ids[keep].tolist(), sequence.detection_people[t][keep].tolist(), strict=True):
            person[(i, t)] = p
    return Tracked(Tracks(tuple(frames)), tuple(linking), person)


def own_switches(tracked: Tracked) -> list[tuple[int, tuple[int, ...]]]:
    """(frame, tracks) of each identity switch of the tracker: a track whose true person changes."""
    out = []
    last: dict[int, int] = {}
    for (i, t), p in sorted(tracked.person.items(), key=lambda x: (x[0][1], x[0][0])):
        if p >= 0 and i in last and last[i] != p:
            holders = [j for (j, tt), q in tracked.person.items() if tt == t and q == last[i]]
            out.append((t, (i, *holders)))
        if p >= 0:
            last[i] = p
    return out


@dataclass(frozen=True)
class Injected:
    kind: str
    frame: int
    tracks: tuple[int, ...]


def inject(tracks: Tracks, rng: np.random.Generator, *, every: int = 40) -> tuple[Tracks, list[Injected]]:
    """The tracks with errors injected every ``every`` frames, cycling through the kinds."""
    out: list[Injected] = []
    T = len(tracks.frames)
    for n, f in enumerate(range(every, T - every, every)):
        kind = INJECTED[n % len(INJECTED)]
        ft, prev = tracks.frames[f], tracks.frames[f - 1]
        ids = [int(i) for i in ft.ids if i in prev.ids and len(tracks.frames_of(int(i))) > 3 * every]
        if len(ids) < 2:
            continue
        if kind == "identity":
            c = {i: ft.joints[ft.index_of(i), :15].mean(0) for i in ids}
            pairs = [(np.linalg.norm(c[a] - c[b]), a, b) for a in ids for b in ids if a < b]
            d, a, b = min(pairs)
            if d > 2000:
                continue
            tracks = edits.swap(tracks, a, b, from_frame=f)
            out.append(Injected(kind, f, (a, b)))
        elif kind == "fragment":
            a = int(rng.choice(ids))
            gap = int(rng.integers(3, 20))
            new = tracks.next_id()
            tracks = edits.delete(tracks, a, from_frame=f, to_frame=f + gap - 1)
            tracks = edits.relabel(tracks, a, new, from_frame=f + gap)
            out.append(Injected(kind, f, (a, new)))
        elif kind == "ghost":
            a = int(rng.choice(ids))
            new = tracks.next_id()
            length = int(rng.integers(2, 8))
            offset = np.array([rng.choice([60.0, 700.0]), 0.0, 0.0])
            changed = {}
            for k in range(f, min(f + length, T)):
                fk = tracks.frames[k]
                row = fk.index_of(a)
                if row is None:
                    break
                pose = fk.joints[row] + offset + rng.normal(0, 30.0, fk.joints[row].shape)
                changed[k] = FrameTracks(
                    fk.frame,
                    np.append(fk.ids, new),
                    np.append(fk.scores, rng.uniform(0.2, 0.5)),
                    np.concatenate([fk.joints, pose[None]]),
                )
            tracks = tracks.replace_frames(changed)
            out.append(Injected(kind, f, (new,)))
        else:
            a = int(rng.choice(ids))
            row = ft.index_of(a)
            assert row is not None
            joints = ft.joints.copy()
            how = n // len(INJECTED) % 3
            if how == 0:
                joints[row] += rng.normal(0, 1, 3) * [1, 1, 0] * 400 / np.sqrt(2)
            elif how == 1:
                joints[row] = joints[row, list(FLIP)]
            else:
                bone = BONES[int(rng.integers(len(BONES)))]
                joints[row, bone[1]] += (joints[row, bone[1]] - joints[row, bone[0]]) * 0.8
            tracks = tracks.replace_frames({f: FrameTracks(ft.frame, ft.ids, ft.scores, joints)})
            out.append(Injected(kind, f, (a,)))
    return tracks, out


def found(error: Injected, flags: tuple[Flag, ...]) -> bool:
    kinds = FINDS[error.kind]
    for flag in flags:
        if flag.kind not in kinds or not set(error.tracks) <= set(flag.tracks) | _any_of(error):
            continue
        if flag.first_frame - WINDOW <= error.frame <= flag.last_frame + WINDOW:
            return True
    return False


def _any_of(error: Injected) -> set[int]:
    # A fragment is found by a flag on either piece, and a swap by a flag that names both tracks.
    return set(error.tracks[1:]) if error.kind == "fragment" else set()


def flagged_switch(frame: int, ids: tuple[int, ...], flags: tuple[Flag, ...]) -> bool:
    return any(
        flag.kind == "identity"
        and ids[0] in flag.tracks
        and flag.first_frame - WINDOW <= frame <= flag.last_frame + WINDOW
        for flag in flags
    )


# The two trackers: the pipeline's (every cue, on poses as accurate as a good estimate) and a weakened one
# (location alone, on poses as noisy as the shipped 3D weights give, MPJPE ~50 mm), which switches identities.
SETUPS = {
    "full": ("every cue, 25 fps", 25.0, TrackerConfig()),
    "weak": (f"location only, {WEAK_FPS:g} fps", WEAK_FPS, WEAK),
}


def recall_table(
    *, sequences: int = 3, frames: int = 1500, people: int = 10, seed: int = 0, config: ReviewConfig | None = None
) -> str:
    config = config or ReviewConfig()
    recall = {name: {k: [0, 0] for k in INJECTED} for name in SETUPS}
    base_flags = {name: {k: 0 for k in KINDS} for name in SETUPS}
    own = {name: [0, 0] for name in SETUPS}
    ms: list[float] = []
    minutes = sequences * frames / 25.0 / 60
    for k in range(sequences):
        for name, (_, fps, tracker_config) in SETUPS.items():
            count = int(round(frames * fps / 25.0))  # the same minutes of footage
            seq_config = SequenceConfig(num_people=people, num_frames=count, fps=fps, ghost_rate=0.0)
            seq = make_sequence(seq_config, seed=seed + k)
            half = seq_config.space_mm / 2
            bounds = space_bounds(np.zeros(3), np.array([2 * half, 2 * half, 2000.0]))
            tracked = track(seq, tracker_config)
            risks = link_risks(tracked.linking, config)
            start = time.perf_counter()
            queue = build_queue(tracked.tracks, config=config, fps=fps, bounds=bounds, links=risks)
            ms.append(1000 * (time.perf_counter() - start) / count)
            for frame, ids in own_switches(tracked):
                own[name][1] += 1
                own[name][0] += flagged_switch(frame, ids, queue.flags)
            for flag in queue.flags:
                base_flags[name][flag.kind] += 1
            injected, errors = inject(tracked.tracks, np.random.default_rng(seed + k))
            flags = build_queue(injected, config=config, fps=fps, bounds=bounds, links=risks).flags
            for e in errors:
                recall[name][e.kind][1] += 1
                recall[name][e.kind][0] += found(e, flags)
    head = "".join(f" {SETUPS[n][0]:>28}" for n in SETUPS)
    lines = [
        f"{sequences} sequence(s) x {minutes / sequences:.1f} min, {people} people, seed {seed}; a flag counts"
        f" within {WINDOW} frames; ghost poses off in the sequences (ghosts are injected)",
        "",
        f"{'injected error: found / of':<28}{head}",
        "-" * (28 + 29 * len(SETUPS)),
    ]
    for kind in INJECTED:
        cells = ""
        for n in SETUPS:
            hit, total = recall[n][kind]
            cells += f" {f'{hit} / {total} ({100 * hit / max(total, 1):.1f}%)':>28}"
        lines.append(f"{kind:<28}{cells}")
    lines += ["", f"{'flags per minute, no injection':<28}{head}", "-" * (28 + 29 * len(SETUPS))]
    for kind in (*KINDS, "all"):
        cells = ""
        for n in SETUPS:
            count = sum(base_flags[n].values()) if kind == "all" else base_flags[n][kind]
            cells += f" {f'{count} ({count / minutes:.2f}/min)':>28}"
        lines.append(f"{kind:<28}{cells}")
    lines += ["", f"{'own ID switches: flagged / of':<28}{head}", "-" * (28 + 29 * len(SETUPS))]
    cells = "".join(f" {f'{own[n][0]} / {own[n][1]}':>28}" for n in SETUPS)
    lines.append(f"{'identity switches':<28}{cells}")
    lines += ["", f"queue cost: {np.median(ms):.3f} ms per frame (median over {len(ms)} builds, {people} people)"]
    return "\n".join(lines)


def sweep(*, sequences: int = 1, frames: int = 1500, people: int = 10, seed: int = 0) -> str:
    """Identity findings against ``swap_margin_mm``: each setup tracked once, the queue built per value."""
    values = (0.0, 30.0, 60.0, 120.0, 250.0)
    rows = {v: {n: [0, 0, 0, 0, 0] for n in SETUPS} for v in values}  # found, injected, base flags, own hit, own
    for k in range(sequences):
        for name, (_, fps, tracker_config) in SETUPS.items():
            count = int(round(frames * fps / 25.0))
            seq = make_sequence(
                SequenceConfig(num_people=people, num_frames=count, fps=fps, ghost_rate=0.0), seed=seed + k
            )
            bounds = space_bounds(np.zeros(3), np.array([seq.config.space_mm, seq.config.space_mm, 2000.0]))
            tracked = track(seq, tracker_config)
            injected, errors = inject(tracked.tracks, np.random.default_rng(seed + k))
            switches = own_switches(tracked)
            for v in values:
                config = ReviewConfig(swap_margin_mm=v)
                risks = link_risks(tracked.linking, config)
                base = build_queue(tracked.tracks, config=config, fps=fps, bounds=bounds, links=risks).flags
                flags = build_queue(injected, config=config, fps=fps, bounds=bounds, links=risks).flags
                row = rows[v][name]
                swaps = [e for e in errors if e.kind == "identity"]
                row[0] += sum(found(e, flags) for e in swaps)
                row[1] += len(swaps)
                row[2] += sum(f.kind == "identity" for f in base)
                row[3] += sum(flagged_switch(f, i, base) for f, i in switches)
                row[4] += len(switches)
    minutes = sequences * frames / 25.0 / 60
    lines = [
        f"swap_margin_mm sweep: {sequences} sequence(s) x {minutes / sequences:.1f} min, {people} people",
        f"{'margin mm':>10}" + "".join(f" | {SETUPS[n][0]:^40}" for n in SETUPS),
        f"{'':>10}" + "".join(f" | {'swaps found':>12} {'identity/min':>13} {'own flagged':>12}" for _ in SETUPS),
    ]
    for v in values:
        cells = ""
        for n in SETUPS:
            f_, i_, b_, h_, o_ = rows[v][n]
            cells += f" | {f'{f_}/{i_}':>12} {b_ / minutes:13.2f} {f'{h_}/{o_}':>12}"
        lines.append(f"{v:10.0f}{cells}")
    return "\n".join(lines)


def truth_switches(tracks: Tracks, truth: Tracks, *, max_mm: float = 500.0) -> list[tuple[int, tuple[int, int]]]:
    """(frame, (old track, new track)) each time a true person's track changes (CLEAR MOT's ID switches,
    matched by mean-joint distance within ``max_mm``)."""
    from scipy.optimize import linear_sum_assignment

    out = []
    holder: dict[int, int] = {}
    for ft in tracks.frames:
        i = truth.position(ft.frame)
        if i is None or not len(ft) or not len(truth.frames[i]):
            continue
        gt = truth.frames[i]
        d = np.linalg.norm(gt.joints[:, None, :15] - ft.joints[None, :, :15], axis=-1).mean(-1)  # (G, P)
        rows, cols = linear_sum_assignment(np.where(d <= max_mm, d, 1e9))
        for g, p in zip(rows.tolist(), cols.tolist(), strict=True):
            if d[g, p] > max_mm:
                continue
            person, track = int(gt.ids[g]), int(ft.ids[p])
            if person in holder and holder[person] != track:
                out.append((ft.frame, (holder[person], track)))
            holder[person] = track
    return out


def session_report(session: str) -> str:
    """The queue against a real run's own mistakes: SESSION/results and SESSION/ground_truth.json (the
    synthetic demo session has both)."""
    from pathlib import Path

    from ..io.results import open_results
    from ..io.reviews import results_queue
    from ..tracks import read_tracks

    folder = Path(session)
    truth = read_tracks(folder / "ground_truth.json")
    with open_results(folder / "results") as results:
        tracks = results.tracks()
        fps = results.meta.frame_rate or 25.0
        start = time.perf_counter()
        queue = results_queue(results)
        ms = 1000 * (time.perf_counter() - start) / max(len(tracks.frames), 1)
    switches = truth_switches(tracks, truth)
    minutes = len(tracks.frames) / fps / 60
    lines = [
        f"{folder.name}: {len(tracks.frames)} frames ({minutes * 60:.1f} s), {len(tracks.ids)} tracks,"
        f" {len(queue.flags)} flags ({len(queue.flags) / minutes:.1f} per minute); queue {ms:.2f} ms per frame",
        f"{'kind':<10} {'flags':>6}",
    ]
    for kind in KINDS:
        lines.append(f"{kind:<10} {sum(f.kind == kind for f in queue.flags):6d}")
    lines.append(f"the run's own ID switches against ground_truth.json: {len(switches)}")
    for frame, (old, new) in switches:
        near = [
            f"{f.kind} {f.first_frame}-{f.last_frame} {list(f.tracks)}"
            for f in queue.flags
            if {old, new} & set(f.tracks) and f.first_frame - WINDOW <= frame <= f.last_frame + WINDOW
        ]
        lines.append(f"  frame {frame}: track {old} -> {new}: {'; '.join(near) if near else 'NOT FLAGGED'}")
    return "\n".join(lines)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--sequences", type=int, default=3)
    parser.add_argument("--frames", type=int, default=1500)
    parser.add_argument("--people", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--sweep", action="store_true", help="instead: identity findings against swap_margin_mm")
    parser.add_argument("--session", help="instead: the queue against a run's own mistakes (needs ground_truth.json)")


def run(args: argparse.Namespace) -> str:
    if args.session:
        return session_report(args.session)
    torch.set_num_threads(1)
    if args.sweep:
        return sweep(sequences=args.sequences, frames=args.frames, people=args.people, seed=args.seed)
    return recall_table(sequences=args.sequences, frames=args.frames, people=args.people, seed=args.seed)

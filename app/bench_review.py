"""Timings of the review panel on a long session: ``python -m app.bench_review [--frames 10000] [--people 10]``.

Builds a session of people walking (``voxeltrack.training.sequences``), links them with the tracker (location only, so
the store holds real linking records with their cost matrices), writes the results store, serves it and
prints: the queue's first computation (what the server does in the background at start), the panel opening
in headless Chromium once it is ready (navigation to the first flag listed), and applying a flag's fix (the
edit plus the queue's recomputation of the frames it touched). The targets are 1 ms per frame and 1 s.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
import urllib.parse
import urllib.request
from pathlib import Path

from voxeltrack.io.results import FrameRecord, ResultsWriter, RunMeta
from voxeltrack.tracking import Tracker, TrackerConfig
from voxeltrack.training.sequences import SequenceConfig, make_sequence
from voxeltrack.volume import Space

from .bench import CHROMIUM, CHROMIUM_ARGS, _free_port
from .settings import Settings
from .synthetic_session import make_walking_scene, write_session


def write_long_session(folder: Path, *, frames: int, people: int) -> Path:
    scene = make_walking_scene(views=3, people=2, frames=frames)
    write_session(folder, scene)
    seq = make_sequence(SequenceConfig(num_people=people, num_frames=frames, ghost_rate=0.01), seed=0)
    space = Space.with_voxel_size([0, 0, 1000], [11000, 11000, 2000], 200.0)
    meta = RunMeta(session=folder.name, cameras=scene.cameras, space=space, frame_rate=seq.config.fps)
    tracker = Tracker(TrackerConfig(use_appearance=False))
    with ResultsWriter(folder / "results", meta) as writer:
        for t, poses in enumerate(seq.detections):
            links = tracker.update(t, poses)
            writer.write(FrameRecord(frame=t, poses=poses, track_ids=links.ids, linking=links.to_json()))
        writer.finish()
    return folder


def _post(url: str, token: str) -> dict:
    request = urllib.request.Request(url, method="POST", headers={"Authorization": f"Bearer {token}"})
    with urllib.request.urlopen(request, timeout=120) as r:
        return json.load(r)


def _get(url: str, token: str) -> dict:
    request = urllib.request.Request(url, headers={"Authorization": f"Bearer {token}"})
    with urllib.request.urlopen(request, timeout=120) as r:
        return json.load(r)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m app.bench_review", description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=10_000)
    parser.add_argument("--people", type=int, default=10)
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)

    from playwright.sync_api import sync_playwright

    from .main import serving

    root = Path(tempfile.mkdtemp(prefix="voxeltrack-bench-review-"))
    try:
        started = time.perf_counter()
        write_long_session(root / "sessions" / "long", frames=args.frames, people=args.people)
        print(f"session: {args.frames} frames, {args.people} people ({time.perf_counter() - started:.1f} s to make)")
        # The queue's first computation alone (the server does it in the background at start), before the
        # server runs, so that nothing shares the process with it.
        from .corrections import Corrections
        from .reviews import Reviews
        from .workspace import Workspace

        workspace = Workspace(root / "sessions")
        corrections = Corrections(workspace)
        corrections.tracks("long")  # tracks.json read, as the server holds it
        cold = []
        for _ in range(2):
            start = time.perf_counter()
            queue = Reviews(workspace, corrections).queue("long")
            cold.append(time.perf_counter() - start)
        settings = Settings(sessions_dir=root / "sessions", port=_free_port(), viser_port=None)
        with serving(settings) as (base, state):
            start = time.perf_counter()
            # The session's own first load (its detections), not the panel's.
            _get(f"{base}/api/sessions/long", settings.token)
            session_load = time.perf_counter() - start
            _get(f"{base}/api/sessions/long/review", settings.token)  # the server's own warm-up is done
            with sync_playwright() as p:
                browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS, headless=True)
                page = browser.new_page(viewport={"width": 1400, "height": 900})
                page.set_default_timeout(120_000)
                opened = []
                for _ in range(3):
                    start = time.perf_counter()
                    page.goto(f"{base}/?session=long&token={settings.token}")
                    page.wait_for_selector("#review-list li")
                    opened.append(time.perf_counter() - start)
                browser.close()
            flag = next(f for f in queue.flags if f.suggestion is not None)
            start = time.perf_counter()
            _post(f"{base}/api/sessions/long/review/{urllib.parse.quote(flag.id, safe='')}/apply", settings.token)
            applied = time.perf_counter() - start
        print(f"{len(queue.flags)} flags")
        print(f"{'what':<58} {'time':>10}")
        print("-" * 70)
        for k, t in enumerate(cold):
            print(f"{f'queue, first computation, links read (try {k + 1})':<58} {t:9.2f}s")
            print(f"{'  per frame':<58} {1000 * t / args.frames:8.3f}ms")
        print(f"{'the session detail, first load (not the panel)':<58} {session_load:9.2f}s")
        for k, t in enumerate(opened):
            print(f"{f'panel open in Chromium, queue ready (try {k + 1})':<58} {t:9.2f}s")
        print(f"{'apply a fix: edit + queue recomputed (POST .../apply)':<58} {applied:9.2f}s")
    finally:
        shutil.rmtree(root, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Timings of the app: page ready, first scene ready, and the server's cost of switching frames.

``python -m app.bench [--views 5] [--people 10] [--voxels 50000] [--frames 40] [--switches 40]`` builds a
synthetic session and results store of that size (``app.synthetic_session``), serves it, opens the page in
headless Chromium (as the browser test does) and prints a table. The frame-switch cost is measured in the
server: the time ``ClientScene.request(frame)`` takes for the connected browser's client, from reading the
record to queueing every scene message (the websocket send runs on viser's own thread and is not counted),
split into the 3D content and the views shown in the camera frustums (which are skipped while a newer frame
is already waiting), with a breakdown of its parts; the target is 30 ms. The frame JSON endpoint is timed too.
"""

from __future__ import annotations

import argparse
import os
import shutil
import socket
import statistics
import tempfile
import time
import urllib.request
from pathlib import Path

import numpy as np

from .frame_view import frame_view
from .overlays import overlay_rgba
from .scene_draw import SceneFrame, skeletons, voxel_cloud
from .scene_panel import set_value
from .settings import Settings
from .synthetic_session import make_walking_scene, write_results, write_session

# Debian's chromium (``.ci/browser-setup.sh``), or the one VOXELTRACK_CHROMIUM names; the browser test uses the same.
CHROMIUM = os.environ.get("VOXELTRACK_CHROMIUM", "/usr/bin/chromium")
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--enable-unsafe-swiftshader",
    "--disable-gpu",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _stats(ms: list[float]) -> str:
    a = np.asarray(ms)
    return f"{a.min():8.1f} {np.median(a):8.1f} {np.percentile(a, 90):8.1f} {a.max():8.1f}"


def _parts(state, name: str, frames: list[int]) -> dict[str, list[float]]:
    """The frame switch's parts, timed one by one (same work as ``ClientScene._draw``, no messages)."""
    out: dict[str, list[float]] = {k: [] for k in ("read record", "join corrections", "skeletons", "voxels", "views")}
    results = state.workspace.results(name)
    tracks = state.corrections.tracks(name)
    sf = SceneFrame(results.meta.space)
    sizes = tuple(c.image_size for c in results.meta.cameras)
    for f in frames:
        t0 = time.perf_counter()
        record = results.frame(f)
        t1 = time.perf_counter()
        view = frame_view(record, tracks.frames[tracks.position(f)])
        t2 = time.perf_counter()
        skeletons(view, sf, selected=None)
        t3 = time.perf_counter()
        voxel_cloud(view, sf, joint=None, limit=state.settings.scene_max_voxels, min_value=0.15)
        t4 = time.perf_counter()
        for v in range(len(sizes)):
            overlay_rgba(view, v, sizes)
        t5 = time.perf_counter()
        for key, a, b in zip(out, (t0, t1, t2, t3, t4), (t1, t2, t3, t4, t5), strict=True):
            out[key].append((b - a) * 1000)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m app.bench", description=__doc__.splitlines()[0])
    parser.add_argument("--views", type=int, default=5)
    parser.add_argument("--people", type=int, default=10)
    parser.add_argument("--voxels", type=int, default=50_000)
    parser.add_argument("--frames", type=int, default=40)
    parser.add_argument("--switches", type=int, default=40)
    args = parser.parse_args(argv)  # None: the program's own command line (`voxeltrack bench app` runs it so)

    from playwright.sync_api import sync_playwright

    from .main import serving

    root = Path(tempfile.mkdtemp(prefix="voxeltrack-bench-"))
    try:
        t = time.perf_counter()
        scene = make_walking_scene(views=args.views, people=args.people, frames=args.frames, voxel_mm=50.0)
        write_session(root / "sessions" / "bench", scene)
        write_results(root / "sessions" / "bench" / "results", scene, session="bench", voxels=args.voxels)
        build_s = time.perf_counter() - t
        settings = Settings(sessions_dir=root / "sessions", port=_free_port(), viser_port=_free_port())
        rows: list[tuple[str, str]] = []
        with serving(settings) as (base, state), sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS, headless=True)
            page = browser.new_page(viewport={"width": 1400, "height": 900})
            t = time.perf_counter()
            page.goto(f"{base}/?token={settings.token}")
            page.wait_for_selector("body[data-ready='1']")
            page_ready = time.perf_counter() - t
            t = time.perf_counter()
            page.click("#sessions li[data-name='bench']")
            assert state.scene is not None
            view = state.scene.wait_for_client(timeout=120)
            if view is None:
                raise RuntimeError("no scene client drew a frame within 120 s")
            scene_ready = time.perf_counter() - t
            set_value(view.panel.voxel_min, 0.15)  # draw every stored voxel: the worst case
            rng = np.random.default_rng(0)
            frames = [int(f) for f in rng.integers(0, args.frames, size=args.switches)]
            switch_ms, scene_ms, views_ms = [], [], []
            for f in frames:
                view.wait_idle(timeout=30)  # so that this call draws the frame itself
                t = time.perf_counter()
                view.request(f)
                switch_ms.append((time.perf_counter() - t) * 1000)
                scene_ms.append(view.last_draw_ms)
                views_ms.append(view.last_views_ms)
            parts = _parts(state, "bench", frames)
            api_ms = []
            for f in frames[:20]:
                t = time.perf_counter()
                with urllib.request.urlopen(
                    f"{base}/api/sessions/bench/frames/{f}?voxels=2000&token={settings.token}"
                ) as r:
                    r.read()
                api_ms.append((time.perf_counter() - t) * 1000)
            browser.close()
        rows.append(("build synthetic store (s)", f"{build_s:.1f}"))
        rows.append(("page ready: goto -> session list shown (s)", f"{page_ready:.2f}"))
        rows.append(("first scene ready: click session -> client drew frame (s)", f"{scene_ready:.2f}"))
        print(f"\nVoxelTrack app benchmark: {args.views} views, {args.people} people, {args.voxels} voxels/frame")
        for label, value in rows:
            print(f"  {label:<60} {value:>8}")
        print(f"\n  {'per frame switch (ms)':<40} {'min':>8} {'median':>8} {'p90':>8} {'max':>8}")
        print(f"  {'scene: ClientScene.request(frame)':<40} {_stats(switch_ms)}   (target <= 30)")
        print(f"  {'  of which 3D (skeletons, voxels, peaks)':<40} {_stats(scene_ms)}")
        print(f"  {'  of which views in the frustums':<40} {_stats(views_ms)}")
        for key, ms in parts.items():
            print(f"  {'  part: ' + key:<40} {_stats(ms)}")
        print(f"  {'API: GET frames/{i}?voxels=2000':<40} {_stats(api_ms)}")
        print(f"  (median of the parts sums to {sum(statistics.median(v) for v in parts.values()):.1f} ms)")
    finally:
        shutil.rmtree(root, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

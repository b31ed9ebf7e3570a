"""End to end in a real browser (headless Chromium driven by Playwright): upload a session through the page,
run it, open the 3D scene, scrub, click a skeleton, relabel its track in the page's Tracks panel (the scene's
panel selects, the page edits), export, and check the export carries the edit; the scene's screenshot must not
be blank.

Needs Debian's chromium at /usr/bin/chromium (``.ci/browser-setup.sh``); skipped where it is missing.
"""

from __future__ import annotations

import json
import os
import shutil
import time
import urllib.request
from pathlib import Path

import cv2
import numpy as np
import pytest

from app.bench import CHROMIUM, CHROMIUM_ARGS
from voxeltrack.tracks import read_tracks

from .conftest import TOKEN, zip_folder
from .live_server import live_server, wait_until

pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(not Path(CHROMIUM).exists() or shutil.which(CHROMIUM) is None, reason="no chromium"),
]


def _get(url: str):
    with urllib.request.urlopen(url + ("&" if "?" in url else "?") + f"token={TOKEN}", timeout=10) as r:
        return json.load(r)


def _screen_point(client: dict, point_scene: np.ndarray) -> tuple[float, float]:
    """Where a scene point (m) appears in the client's canvas (css px): viser's cameras use OpenCV's axes,
    ``wxyz`` is R_world_camera and ``fov`` the vertical field of view."""
    w, x, y, z = client["camera_wxyz"]
    R = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )
    p = R.T @ (point_scene - np.asarray(client["camera_position"]))
    width, height = client["image_size"]
    f = (height / 2) / np.tan(client["camera_fov"] / 2)
    return width / 2 + f * p[0] / p[2], height / 2 + f * p[1] / p[2]


def test_upload_run_scrub_click_relabel_export_in_a_browser(tmp_path: Path, session_folder: Path, real_pipeline: str):
    from playwright.sync_api import sync_playwright

    from app.scene_draw import SceneFrame

    archive = tmp_path / "demo.zip"
    archive.write_bytes(zip_folder(session_folder))
    with live_server(tmp_path / "sessions", runner=real_pipeline, token=TOKEN) as (base, state), sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS, headless=True)
        page = browser.new_page(viewport={"width": 1400, "height": 900}, accept_downloads=True)
        # Software WebGL on two busy cores can take tens of seconds to bring the scene's page up.
        page.set_default_timeout(90_000)
        external: list[str] = []
        page.on(
            "request",
            lambda r: (
                None
                if r.url.startswith(("http://127.0.0.1", "ws://127.0.0.1", "data:", "blob:"))
                else external.append(r.url)
            ),
        )
        page.goto(base + f"/?token={TOKEN}")
        page.wait_for_selector("body[data-ready='1']")

        # Upload through the form (the progress bar shows while it goes), then run.
        page.fill("#upload-name", "demo")
        page.set_input_files("#upload-archive", str(archive))
        page.click("#upload-button")
        page.wait_for_function("document.querySelector('#upload-message').textContent.startsWith('Uploaded')")
        page.click("#run-start")
        page.wait_for_selector("#views canvas", timeout=120_000)
        assert page.text_content("#run-state").startswith(("done", "results"))

        # The scene: this browser's client opens the uploaded session by itself.
        view = state.scene.wait_for_client(timeout=60)
        assert view is not None and view.session == "demo"
        scene = page.frame_locator("#scene")
        # force=True: the scene renders with software WebGL, whose animation frames come too slowly under load
        # for Playwright's "stable element" wait; the click is still a real pointer click at the button.
        for _ in range(2):  # scrub: two steps forward in the scene's own panel
            scene.get_by_role("button", name="Step", exact=True).click(force=True)
        wait_until(lambda: view.frame == 2, what="the scene at frame 2")
        page.wait_for_function("document.querySelector('#frame').value === '2'")  # the page follows

        # Click a joint (the mid-hip) of a tracked person, where the client's camera shows it.
        client = next(c for c in _get(base + "/api/viewer/clients") if c["client_id"] == view.client.client_id)
        frame = _get(base + "/api/sessions/demo/frames/2?voxels=0")
        person = next(q for q in frame["people"] if q["id"] >= 0)
        target, new_id = person["id"], 700 + person["id"]
        meta = state.workspace.results("demo").meta
        hip = SceneFrame(meta.space).points(np.array(person["joints"][2]))
        u, v = _screen_point(client, hip.astype(np.float64))
        page.locator("#scene").click(position={"x": u, "y": v})
        wait_until(lambda: view.selected == target, what=f"track {target} selected by the click")
        page.wait_for_function(f"document.querySelector('#selected-track').textContent === '#{target}'")

        # The scene's panel names the selection and has no edit buttons of its own; relabel it from the page.
        assert scene.get_by_role("button", name="Relabel").count() == 0
        page.fill("#edit-new-id", str(new_id))
        page.click("#edit-form button[data-op='relabel']")
        page.wait_for_selector(f"#tracks tbody tr[data-id='{new_id}']")
        wait_until(lambda: new_id in view._drawn_ids.tolist(), what="the scene redrawn with the new id")
        assert view.selected == new_id  # the scene's selection followed the relabelled track, as the page's did

        # Export tracks.json from the page: the file carries the edit.
        with page.expect_download() as download:
            page.click("#exports a[data-export='tracks.json']")
        saved = tmp_path / "export.json"
        download.value.save_as(saved)
        tracks = read_tracks(saved)
        assert new_id in tracks.ids and target not in tracks.ids and len(tracks) == 4
        assert 2 in tracks.frames_of(new_id)

        # Smoothed from the page: the same people, the joints low-passed; the review log's link stays as it was.
        page.fill("#export-smooth", "4")
        with page.expect_download() as download:
            page.click("#exports a[data-export='tracks.json']")
        download.value.save_as(tmp_path / "smoothed.json")
        smoothed = read_tracks(tmp_path / "smoothed.json")
        assert [ft.ids.tolist() for ft in smoothed.frames] == [ft.ids.tolist() for ft in tracks.frames]
        assert any(not np.allclose(a.joints, b.joints) for a, b in zip(smoothed.frames, tracks.frames, strict=True))
        assert "smooth" not in (page.get_attribute("#exports a[data-export='review.json']", "href") or "")

        # The scene is drawn: its screenshot is far from one flat colour.
        time.sleep(1.0)
        shot = tmp_path / "scene.png"
        page.locator("#scene").screenshot(path=str(shot))
        image = cv2.imread(str(shot))
        left = image[:, : image.shape[1] * 2 // 3]  # left of the GUI panel
        assert left.std() > 10, f"scene screenshot looks blank (std {left.std():.1f})"
        out = os.environ.get("VOXELTRACK_SCREENSHOT_DIR")
        if out:
            shutil.copy(shot, Path(out) / "scene.png")
        # A second browser tab is a client of its own: it opens at the first frame while the first stays at
        # frame 2, and it shows the relabelled track.
        other = browser.new_page(viewport={"width": 1000, "height": 700})
        other.set_default_timeout(90_000)
        other.goto(base + f"/?session=demo&token={TOKEN}")
        second = wait_until(
            lambda: next((c for c in state.scene.clients.values() if c is not view and c.frames_drawn), None),
            timeout=90,
            what="a second scene client",
        )
        assert second.session == "demo" and second.frame == 0 and view.frame == 2
        drawn = second._drawn_ids[second._drawn_ids >= 0]
        assert sorted(drawn.tolist()) == sorted(state.corrections.tracks("demo").frame(0).ids.tolist())
        assert external == [], external
        browser.close()


def test_a_runs_warnings_show_under_its_state_in_a_browser(tmp_path: Path):
    """A run whose records put someone at the space's wall: the page lists the warning `voxeltrack run` prints."""
    from playwright.sync_api import sync_playwright

    from app.synthetic_session import make_walking_scene, write_session

    sessions = tmp_path / "sessions"
    write_session(sessions / "demo", make_walking_scene(views=3, people=2, frames=8))
    with live_server(sessions, runner="tests.app.runners:walled", token=TOKEN) as (base, _), sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS, headless=True)
        page = browser.new_page(viewport={"width": 1400, "height": 900})
        page.set_default_timeout(90_000)
        page.goto(base + f"/?session=demo&token={TOKEN}")
        page.wait_for_selector("#run-start:not([disabled])")
        assert page.locator("#run-warnings li").count() == 0
        page.click("#run-start")
        page.wait_for_selector("#run-warnings li")
        text = page.text_content("#run-warnings li")
        assert text.startswith("warning: in 8 of 8 frames") and "capture space's wall" in text, text
        assert page.text_content("#run-state").startswith(("done", "results"))
        browser.close()

"""The review panel in a real browser (headless Chromium, Playwright): open a session, take the top flag with
the keyboard (the view strip and this tab's 3D scene go to its frame, its tracks highlighted), apply its fix,
see the tracks change, undo it, dismiss another flag, reload, and find the dismissal kept."""

from __future__ import annotations

import json
import shutil
import urllib.request
from pathlib import Path

import pytest

from app.bench import CHROMIUM, CHROMIUM_ARGS
from app.synthetic_session import make_walking_scene, write_session

from ..review_scenes import FRAMES, SWAP_AT, with_errors, write_store
from .conftest import TOKEN
from .live_server import live_server, wait_until

pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(not Path(CHROMIUM).exists() or shutil.which(CHROMIUM) is None, reason="no chromium"),
]


def _get(url: str):
    request = urllib.request.Request(url, headers={"Authorization": f"Bearer {TOKEN}"})
    with urllib.request.urlopen(request, timeout=10) as r:
        return json.load(r)


def test_pick_apply_undo_dismiss_reload_in_a_browser(tmp_path: Path):
    from playwright.sync_api import sync_playwright

    sessions = tmp_path / "sessions"
    write_session(
        sessions / "demo", make_walking_scene(views=3, people=2, frames=FRAMES)
    )  # as many frames as the store
    write_store(sessions / "demo" / "results", with_errors())
    with live_server(sessions, token=TOKEN) as (base, state), sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS, headless=True)
        page = browser.new_page(viewport={"width": 1400, "height": 900})
        page.set_default_timeout(90_000)
        page.goto(base + f"/?session=demo&token={TOKEN}")
        page.wait_for_selector("#review-list li")

        def ids_at(frame: int) -> list[int]:
            return [q["id"] for q in _get(f"{base}/api/sessions/demo/frames/{frame}?voxels=0")["people"]]

        before = ids_at(SWAP_AT)
        view = wait_until(lambda: state.scene.wait_for_client(timeout=1), timeout=90, what="the scene's client")
        page.keyboard.press("n")  # the top flag: the swap
        page.wait_for_function(f"document.querySelector('#frame').value === '{SWAP_AT}'")
        top = page.locator("#review-list li.current")
        assert "identity" in top.text_content() and "#1 #2" in top.text_content()
        assert "swap #1 and #2 from frame" in page.text_content("#review-current")
        wait_until(
            lambda: view.frame == SWAP_AT and view.highlighted == (1, 2), timeout=60, what="the scene at the flag"
        )

        page.keyboard.press("a")  # apply its fix
        page.wait_for_selector("#history li")
        assert ids_at(SWAP_AT) == [{1: 2, 2: 1}.get(i, i) for i in before]
        assert "swap tracks 1 and 2" in page.text_content("#history li")

        page.click("#undo")
        page.wait_for_selector("#history li.undone")
        assert ids_at(SWAP_AT) == before

        page.click("#review-list li:has-text('ghost')")
        page.click("#review-dismiss")
        page.wait_for_function("document.querySelector('#review-counts').textContent.includes('1 dismissed')")
        assert page.locator("#review-list li:has-text('ghost')").count() == 0  # hidden once dismissed

        page.reload()
        page.wait_for_selector("#review-list li")
        assert "1 dismissed" in page.text_content("#review-counts")
        page.check("#review-show-done")
        assert page.locator("#review-list li.dismissed:has-text('ghost')").count() == 1
        browser.close()

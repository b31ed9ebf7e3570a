"""The 3D scene's server starts with the app, reports the port viser really got, and the app serves viser's
own client page."""

from __future__ import annotations

import socket

import viser

from .conftest import make_client
from .live_server import free_port


def test_scene_server_moves_to_a_free_port_and_says_which(sessions_dir):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        with make_client(sessions_dir, viser_port=port) as client:
            info = client.get("/api/viewer").json()
            assert info["available"] is True and info["port"] != port and info["port"] > 0
            assert client.get("/api/viewer/clients").json() == []
            page = client.get("/viewer/")
            assert page.status_code == 200 and "text/html" in page.headers["content-type"]
            assert viser.__version__ in page.text or "viser" in page.text.lower()


def test_scene_server_starts_without_printing_viser_s_banner(sessions_dir, capfd):
    capfd.readouterr()
    with make_client(sessions_dir, viser_port=free_port()) as client:
        port = client.get("/api/viewer").json()["port"]
        out, err = capfd.readouterr()
    assert port > 0 and str(port) not in out + err and "viser" not in out + err


def test_without_a_scene_server_the_viewer_says_so(client):
    assert client.get("/api/viewer").json() == {"available": False, "port": None, "client_url": "/viewer/"}


def test_page_and_its_assets_are_served_with_no_outside_references(client):
    page = client.get("/")
    assert page.status_code == 200 and "<iframe" in page.text
    for asset in ("/static/app.js", "/static/app.css"):
        r = client.get(asset)
        assert r.status_code == 200, asset
        assert "http://" not in r.text and "https://" not in r.text, asset
    assert "http://" not in page.text and "https://" not in page.text

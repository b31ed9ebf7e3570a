"""Who may use the app: the token, the Host allow-list, Origin checks, on the API and the viewer's websocket."""

from __future__ import annotations

from pathlib import Path

import pytest
import viser
from fastapi.testclient import TestClient
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

from app.main import create_app
from app.settings import Settings

from .conftest import TOKEN, make_client, zip_folder
from .live_server import free_port, live_server

EVIL = "http://evil.example"


@pytest.fixture
def anonymous(sessions_dir: Path):
    """A client of an app with token TOKEN that sends no token, as another site's page would."""
    app = create_app(Settings(sessions_dir=sessions_dir, viser_port=None, token=TOKEN))
    with TestClient(app, base_url="http://127.0.0.1") as c:
        yield c


def _bearer(token: str = TOKEN) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


def test_api_needs_the_token(anonymous: TestClient):
    r = anonymous.get("/api/sessions")
    assert r.status_code == 401 and "token" in r.json()["detail"]
    assert anonymous.get("/api/sessions", headers=_bearer("not-it")).status_code == 401
    assert anonymous.get("/api/sessions", headers=_bearer()).status_code == 200
    assert anonymous.get(f"/api/sessions?token={TOKEN}").status_code == 200  # what <img> and EventSource use
    assert anonymous.get("/api/sessions?token=nope").status_code == 401


def test_the_page_and_its_assets_load_without_the_token(anonymous: TestClient):
    for path in ("/", "/static/app.js", "/healthz", "/openapi.json"):
        assert anonymous.get(path).status_code == 200, path


def test_a_cross_site_form_post_changes_nothing(anonymous: TestClient, sessions_dir: Path, session_folder: Path):
    """A form on another site can send a multipart upload (a simple request) and put the token in the URL, but
    cannot set the Authorization header or a same-origin Origin: every such request is refused."""
    files = {"archive": ("s.zip", zip_folder(session_folder), "application/zip")}
    assert anonymous.post("/api/sessions", data={"name": "x"}, files=files).status_code == 401
    r = anonymous.post(f"/api/sessions?token={TOKEN}", data={"name": "x"}, files=files)
    assert r.status_code == 401 and "Authorization" in r.json()["detail"]
    r = anonymous.post("/api/sessions", data={"name": "x"}, files=files, headers={"Origin": EVIL, **_bearer()})
    assert r.status_code == 403
    for path in ("/api/sessions/x/run", "/api/sessions/x/run/cancel", "/api/sessions/x/edits/undo"):
        assert anonymous.post(path).status_code == 401
        assert anonymous.post(f"{path}?token={TOKEN}").status_code == 401
    assert not (sessions_dir / "x").exists()


def test_foreign_origins_and_hosts_are_refused(client: TestClient):
    assert client.get("/api/sessions", headers={"Origin": EVIL}).status_code == 403
    assert client.get("/api/sessions", headers={"Origin": "null"}).status_code == 403
    assert client.get("/api/sessions", headers={"Origin": "http://127.0.0.1"}).status_code == 200  # its own
    r = client.get("/api/sessions", headers={"Host": "attacker.example"})  # DNS rebinding
    assert r.status_code == 403 and "attacker.example" in r.json()["detail"]
    assert client.get("/", headers={"Host": "attacker.example"}).status_code == 403
    assert client.get("/api/sessions", headers={"Host": "localhost:8000"}).status_code == 200


def test_allowed_hosts_extend_the_localhost_names(sessions_dir: Path):
    with make_client(sessions_dir, allowed_hosts=("localhost", "studio.lan")) as c:
        assert c.get("/api/sessions", headers={"Host": "studio.lan:8000"}).status_code == 200
        assert c.get("/api/sessions", headers={"Host": "other.lan"}).status_code == 403


def test_the_token_comes_from_the_environment_or_is_fresh(monkeypatch, tmp_path: Path):
    monkeypatch.setenv("VOXELTRACK_TOKEN", "from-env")
    assert Settings(sessions_dir=tmp_path).token == "from-env"
    monkeypatch.delenv("VOXELTRACK_TOKEN")
    a, b = Settings(sessions_dir=tmp_path), Settings(sessions_dir=tmp_path)
    assert a.token != b.token and len(a.token) >= 32
    assert a.url == f"http://127.0.0.1:8000/?token={a.token}"
    with pytest.raises(ValueError, match="token"):
        Settings(sessions_dir=tmp_path, token="")


def test_the_viewer_websocket_needs_the_token_and_the_apps_origin(tmp_path: Path):
    protocol = [f"viser-v{viser.__version__}"]
    with live_server(tmp_path / "sessions", token=TOKEN) as (base, state):
        port, app_port = state.scene.port, state.settings.port
        url = f"ws://127.0.0.1:{port}/"
        page = f"http://127.0.0.1:{app_port}"
        refused = [
            (url, page),  # no token
            (f"{url}?token=wrong", page),
            (f"{url}?token={TOKEN}", EVIL),  # another site's page, with a stolen token
            (f"{url}?token={TOKEN}", f"http://127.0.0.1:{free_port()}"),
        ]
        for target, origin in refused:
            with pytest.raises(InvalidStatus) as e:
                connect(target, origin=origin, subprotocols=protocol, open_timeout=10).close()  # type: ignore[arg-type]
            assert e.value.response.status_code in (401, 403), (target, origin)
        with pytest.raises(InvalidStatus):
            connect(f"{url}?token={TOKEN}", additional_headers={"Host": "attacker.example"}, open_timeout=10)
        with connect(f"{url}?token={TOKEN}", origin=page, subprotocols=protocol, open_timeout=10) as ws:  # type: ignore[arg-type]
            assert ws.subprotocol == protocol[0]

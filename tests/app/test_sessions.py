"""Sessions API: upload in every accepted form, refusal of every unsafe or broken upload, inspect, delete."""

from __future__ import annotations

import io
import json
import stat
import tarfile
import zipfile
from pathlib import Path

import pytest

from .conftest import make_client, tar_folder, tree, zip_folder

ZIP = {"content-type": "application/zip"}


def _upload(client, name: str, data: bytes, headers=ZIP):
    return client.post(f"/api/sessions?name={name}", content=data, headers=headers)


def _assert_refused_cleanly(client, response, status: int, words: str, tmp_path: Path, before: set[str]):
    """A refusal: the status, a one-line message that says why, nothing left anywhere, the server serving."""
    assert response.status_code == status, response.text
    detail = response.json()["detail"]
    assert "\n" not in detail and words in detail, detail
    assert tree(tmp_path) == before  # nothing written outside (or inside) the sessions folder
    assert client.get("/api/sessions").status_code == 200


def test_upload_zip_creates_session_with_its_cameras(client, session_folder, sessions_dir):
    r = _upload(client, "demo", zip_folder(session_folder))
    assert r.status_code == 201, r.text
    body = r.json()
    assert body["name"] == "demo" and body["cameras"] == ["0", "1", "2"] and body["num_frames"] == 4
    assert not body["has_results"] and body["job"] is None
    assert (sessions_dir / "demo" / "calibration.json").is_file()
    assert [s["name"] for s in client.get("/api/sessions").json()] == ["demo"]
    assert list((sessions_dir / ".incoming").iterdir()) == []


@pytest.mark.parametrize("mode", ["w", "w:gz", "w:bz2"])
def test_upload_tar_in_any_compression(client, session_folder, mode):
    r = _upload(client, "demo", tar_folder(session_folder, mode), {"content-type": "application/octet-stream"})
    assert r.status_code == 201, r.text
    assert r.json()["cameras"] == ["0", "1", "2"]


def test_upload_zip_without_top_folder(client, session_folder):
    r = _upload(client, "flat", zip_folder(session_folder, top=False))
    assert r.status_code == 201, r.text


def test_upload_multipart_archive_and_multipart_files(client, session_folder):
    r = client.post(
        "/api/sessions",
        data={"name": "one"},
        files={"archive": ("demo.zip", zip_folder(session_folder), "application/zip")},
    )
    assert r.status_code == 201, r.text
    files = [
        ("files", (str(p.relative_to(session_folder.parent)), p.read_bytes(), "application/json"))
        for p in sorted(session_folder.rglob("*"))
        if p.is_file()
    ]
    r = client.post("/api/sessions", data={"name": "two"}, files=files)
    assert r.status_code == 201, r.text
    assert r.json()["cameras"] == ["0", "1", "2"]


def test_inspect_gives_cameras_and_space(client, session_folder):
    _upload(client, "demo", zip_folder(session_folder))
    body = client.get("/api/sessions/demo").json()
    assert [c["name"] for c in body["camera_params"]] == ["0", "1", "2"]
    cam = body["camera_params"][0]
    assert len(cam["K"]) == 3 and cam["image_size"] == [640, 480] and len(cam["dist"]) == 5
    assert body["space"]["size"] == [8000.0, 8000.0, 2000.0] and body["has_images"] is False


def test_delete_removes_the_session(client, session_folder, sessions_dir):
    _upload(client, "demo", zip_folder(session_folder))
    assert client.delete("/api/sessions/demo").status_code == 204
    assert not (sessions_dir / "demo").exists()
    assert client.get("/api/sessions/demo").status_code == 404
    assert client.delete("/api/sessions/demo").status_code == 404


def test_same_name_twice_is_a_conflict(client, session_folder, tmp_path):
    assert _upload(client, "demo", zip_folder(session_folder)).status_code == 201
    before = tree(tmp_path)
    r = _upload(client, "demo", zip_folder(session_folder))
    _assert_refused_cleanly(client, r, 409, "already exists", tmp_path, before)


def _evil_zip(entries: list[tuple[str, bytes]], *, symlink: str | None = None) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        for name, data in entries:
            zf.writestr(name, data)
        if symlink is not None:
            info = zipfile.ZipInfo(symlink)
            info.external_attr = (stat.S_IFLNK | 0o777) << 16
            zf.writestr(info, "/etc/passwd")
    return buf.getvalue()


def _calibration(session_folder: Path) -> bytes:
    return (session_folder / "calibration.json").read_bytes()


@pytest.mark.parametrize(
    ("entry", "words"),
    [
        ("../escape.json", "outside the session"),
        ("demo/../../escape.json", "outside the session"),
        ("/abs/escape.json", "absolute path"),
        ("C:/escape.json", "absolute path"),
        ("demo\\..\\escape.json", "backslash"),
    ],
)
def test_zip_with_paths_out_of_the_session_is_refused(client, session_folder, tmp_path, entry, words):
    client.get("/api/sessions")  # the sessions folder exists before the snapshot
    before = tree(tmp_path)
    data = _evil_zip([("demo/calibration.json", _calibration(session_folder)), (entry, b"{}")])
    _assert_refused_cleanly(client, _upload(client, "demo", data), 400, words, tmp_path, before)
    assert not (tmp_path / "escape.json").exists() and not Path("/abs/escape.json").exists()


def test_zip_with_symlink_is_refused(client, session_folder, tmp_path):
    before = tree(tmp_path)
    data = _evil_zip([("demo/calibration.json", _calibration(session_folder))], symlink="demo/detections/0.json")
    _assert_refused_cleanly(client, _upload(client, "demo", data), 400, "symbolic link", tmp_path, before)


def test_tar_with_symlink_or_hardlink_or_traversal_is_refused(client, session_folder, tmp_path):
    before = tree(tmp_path)
    for kind, name, words in (
        (tarfile.SYMTYPE, "demo/link", "is a link"),
        (tarfile.LNKTYPE, "demo/hard", "is a link"),
    ):
        buf = io.BytesIO()
        with tarfile.open(fileobj=buf, mode="w:gz") as tf:
            tf.add(session_folder, arcname="demo")
            info = tarfile.TarInfo(name)
            info.type, info.linkname = kind, "/etc/passwd"
            tf.addfile(info)
        _assert_refused_cleanly(client, _upload(client, "demo", buf.getvalue()), 400, words, tmp_path, before)
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w") as tf:
        data = b"{}"
        info = tarfile.TarInfo("../../escape.json")
        info.size = len(data)
        tf.addfile(info, io.BytesIO(data))
    _assert_refused_cleanly(
        client, _upload(client, "demo", buf.getvalue()), 400, "outside the session", tmp_path, before
    )


def test_not_an_archive_is_refused(client, tmp_path):
    client.get("/api/sessions")
    before = tree(tmp_path)
    r = _upload(client, "demo", b"this is not an archive at all" * 10)
    _assert_refused_cleanly(client, r, 415, "not a zip or tar archive", tmp_path, before)
    r = client.post("/api/sessions?name=demo", content=b"{}", headers={"content-type": "application/json"})
    _assert_refused_cleanly(client, r, 415, "cannot take an upload of type", tmp_path, before)


@pytest.mark.parametrize("name", ["../up", "a/b", ".hidden", "x" * 65, "has space", "..", "semi;colon"])
def test_session_names_with_path_characters_are_refused(client, session_folder, tmp_path, name):
    client.get("/api/sessions")
    before = tree(tmp_path)
    r = client.post("/api/sessions", params={"name": name}, content=zip_folder(session_folder), headers=ZIP)
    _assert_refused_cleanly(client, r, 400, "is not allowed", tmp_path, before)


def test_upload_over_the_size_limit_is_refused(sessions_dir, session_folder, tmp_path):
    data = zip_folder(session_folder)
    with make_client(sessions_dir, max_upload_bytes=len(data) - 1) as client:
        before = tree(tmp_path)
        _assert_refused_cleanly(client, _upload(client, "demo", data), 413, "limit", tmp_path, before)

        def chunks():  # no Content-Length: the limit must hold on the stream itself
            yield data[:1000]
            yield data[1000:]

        r = client.post("/api/sessions?name=demo", content=chunks(), headers=ZIP)
        _assert_refused_cleanly(client, r, 413, "limit", tmp_path, before)


def test_zip_bomb_is_refused_by_its_unpacked_size(sessions_dir, session_folder, tmp_path):
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("demo/calibration.json", _calibration(session_folder))
        zf.writestr("demo/videos/0.mp4", b"\0" * (20 << 20))  # 20 MB of zeros: a 20 kB member
    data = buf.getvalue()
    assert len(data) < 100_000
    with make_client(sessions_dir, max_unpacked_bytes=10 << 20) as client:
        before = tree(tmp_path)
        _assert_refused_cleanly(client, _upload(client, "demo", data), 413, "unpacks to", tmp_path, before)


def test_zip_bomb_with_lying_headers_stops_at_the_limit(sessions_dir, session_folder, tmp_path):
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("demo/calibration.json", _calibration(session_folder))
        zf.writestr("demo/big.bin", b"\0" * (4 << 20))
    data = bytearray(buf.getvalue())
    # Patch the central directory's uncompressed size of big.bin to 1 byte: the declared total passes.
    at = data.rfind(b"PK\x01\x02")
    assert data[at + 46 : at + 46 + 12] == b"demo/big.bin"
    data[at + 24 : at + 28] = (1).to_bytes(4, "little")
    with make_client(sessions_dir, max_unpacked_bytes=1 << 20) as client:
        before = tree(tmp_path)
        r = _upload(client, "demo", bytes(data))
        assert r.status_code in (400, 413), r.text  # stopped by the counted copy (or zipfile's own size check)
        _assert_refused_cleanly(client, r, r.status_code, "", tmp_path, before)


def test_bad_calibration_gives_the_loaders_one_line_message(client, session_folder, tmp_path):
    (session_folder / "calibration.json").write_text(json.dumps({"0": {"R": [[1, 0], [0, 1]], "fx": "wide"}}))
    client.get("/api/sessions")
    before = tree(tmp_path)
    r = _upload(client, "demo", zip_folder(session_folder))
    assert r.status_code == 422, r.text
    detail = r.json()["detail"]
    assert detail.startswith("demo/calibration.json: ") and "\n" not in detail, detail
    assert ".incoming" not in detail
    assert tree(tmp_path) == before and client.get("/api/sessions").json() == []


def test_upload_without_calibration_is_refused(client, session_folder, tmp_path):
    (session_folder / "calibration.json").unlink()
    client.get("/api/sessions")
    before = tree(tmp_path)
    r = _upload(client, "demo", zip_folder(session_folder))
    _assert_refused_cleanly(client, r, 422, "calibration", tmp_path, before)


def test_unknown_session_is_404_with_a_message(client):
    for url in (
        "/api/sessions/nope",
        "/api/sessions/nope/run",
        "/api/sessions/nope/frames/0",
        "/api/sessions/nope/tracks",
    ):
        r = client.get(url)
        assert r.status_code == 404 and "nope" in r.json()["detail"], (url, r.text)


def test_multipart_files_with_paths_out_of_the_session_are_refused(client, session_folder, tmp_path):
    client.get("/api/sessions")
    before = tree(tmp_path)
    files = [
        ("files", ("demo/calibration.json", _calibration(session_folder), "application/json")),
        ("files", ("demo/../../evil.json", b"{}", "application/json")),
    ]
    r = client.post("/api/sessions", data={"name": "demo"}, files=files)
    _assert_refused_cleanly(client, r, 400, "outside the session", tmp_path, before)

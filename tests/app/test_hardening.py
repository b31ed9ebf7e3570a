"""Requests a hostile but legitimate user sends: each gets a 4xx with one line, and nothing is lost."""

from __future__ import annotations

import json
import shutil
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from fastapi.testclient import TestClient

from app.jobs import remove_stale_runs
from app.schemas import content_disposition
from voxeltrack.errors import VoxelTrackError
from voxeltrack.io.journal import Journal

from .conftest import make_client, tar_folder, zip_folder

SLOW = "tests.app.runners:slow"
BROKEN = "tests.app.runners:broken"
FIXTURES = Path(__file__).resolve().parents[1] / "fixtures"
ZIP = {"content-type": "application/zip"}


def _upload(client: TestClient, folder: Path, name: str = "demo"):
    return client.post(f"/api/sessions?name={name}", content=zip_folder(folder), headers=ZIP)


def _one_line_4xx(r, status: int) -> str:
    assert r.status_code == status, (r.status_code, r.text)
    detail = r.json()["detail"]
    assert isinstance(detail, str) and "\n" not in detail and detail
    return detail


# --- 1. ids ------------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "edit",
    [
        {"op": "relabel", "track_id": 1, "new_id": 2**63},
        {"op": "relabel", "track_id": 1, "new_id": 2**64},
        {"op": "relabel", "track_id": 2**64, "new_id": 5},
        {"op": "swap", "id_a": 1, "id_b": 2**64},
        {"op": "split", "track_id": 1, "at_frame": 2, "new_id": 2**64},
        {"op": "split", "track_id": 1, "at_frame": 2**70},
        {"op": "delete", "track_id": 1, "from_frame": -(2**64)},
    ],
)
def test_out_of_range_ids_are_refused_and_not_journaled(client, session_with_results, sessions_dir, edit):
    before = client.get("/api/sessions/demo/tracks").json()
    _one_line_4xx(client.post("/api/sessions/demo/edits", json=edit), 422)
    assert not (sessions_dir / "demo" / "edits.jsonl").exists()
    assert client.get("/api/sessions/demo/tracks").json() == before


def test_a_journal_with_an_out_of_range_id_is_refused_on_load(client, session_with_results, sessions_dir):
    line = {"seq": 0, "op": "edit", "edit": {"op": "relabel", "track_id": 0, "new_id": 2**63}, "time": ""}
    journal = sessions_dir / "demo" / "edits.jsonl"
    journal.write_text(json.dumps(line) + "\n")
    with pytest.raises(VoxelTrackError, match="line 1"):
        Journal(journal)
    detail = _one_line_4xx(client.get("/api/sessions/demo/tracks"), 422)
    assert "edits.jsonl" in detail and str(sessions_dir) not in detail
    assert journal.read_text() == json.dumps(line) + "\n"  # kept as it was, for a person to look at


# --- 3. the app's own files --------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "own", [".job.json", "results/tracks.json", "edits.jsonl", "edits-archive/a.jsonl", "review.json"]
)
def test_uploads_with_the_apps_own_files_are_refused(client, sessions_dir, session_folder, own):
    path = session_folder / own
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"state": "running", "created": 0.0}))
    detail = _one_line_4xx(_upload(client, session_folder), 400)
    assert own.split("/")[0] in detail
    assert not (sessions_dir / "demo").exists()
    shutil.rmtree(session_folder / own.split("/")[0]) if "/" in own else path.unlink()
    assert _upload(client, session_folder).status_code == 201


# --- 4. cancel ---------------------------------------------------------------------------------------------


def test_cancel_right_after_start_ends_cancelled(sessions_dir, session_folder):
    """The worker is still starting (no SIGTERM handler yet) and dies of the signal: it was cancelled, not
    failed, whichever of cancel and the watcher writes last."""
    with make_client(sessions_dir, runner=SLOW) as client:
        assert _upload(client, session_folder).status_code == 201
        state = client.app.state.voxeltrack  # type: ignore[attr-defined]
        for _ in range(5):
            assert client.post("/api/sessions/demo/run").status_code == 202
            r = client.post("/api/sessions/demo/run/cancel")
            assert r.status_code == 200 and r.json()["state"] == "cancelled"
            deadline = time.monotonic() + 20
            while state.jobs._procs and time.monotonic() < deadline:
                time.sleep(0.05)
            time.sleep(0.2)
            job = client.get("/api/sessions/demo/run").json()
            assert job["state"] == "cancelled", job


# --- 5. names and downloads --------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["nl%0A", "a%0Ab", "ok%0D", "x%00"])
def test_names_with_control_characters_are_refused(client, session_folder, sessions_dir, name):
    _one_line_4xx(client.post(f"/api/sessions?name={name}", content=zip_folder(session_folder), headers=ZIP), 400)
    assert [p.name for p in sessions_dir.iterdir() if not p.name.startswith(".")] == []


def test_content_disposition_is_one_valid_header_whatever_the_name():
    header = content_disposition('a"b\\c\nd\u00e9.json')
    assert "\n" not in header and "\r" not in header and header.isascii()
    assert 'filename="a_b_c_d_.json"' in header and "filename*=UTF-8''a%22b%5Cc%0Ad%C3%A9.json" in header


def test_exports_name_the_file(client, session_with_results):
    r = client.get("/api/sessions/demo/exports/tracks.csv")
    assert r.status_code == 200 and 'filename="demo-tracks.csv"' in r.headers["content-disposition"]


# --- 6. malformed requests ---------------------------------------------------------------------------------


def test_malformed_multipart_bodies_get_400(client, sessions_dir):
    r = client.post("/api/sessions", content=b"junk", headers={"content-type": "multipart/form-data; boundary=XYZ"})
    _one_line_4xx(r, 400)
    body = b'--XYZ\r\nContent-Disposition: form-data; name="\xff\xfe"\r\n\r\nx\r\n--XYZ--\r\n'
    r = client.post("/api/sessions", content=body, headers={"content-type": "multipart/form-data; boundary=XYZ"})
    assert "UTF-8" in _one_line_4xx(r, 400)
    assert list((sessions_dir / ".incoming").iterdir()) == []


@pytest.mark.parametrize("content_type", ["application/json", "text/plain", "application/x-www-form-urlencoded", None])
@pytest.mark.parametrize("body", [b"junk", b"\xff\xfe\x00", b'{"op": "delete", "track_id": 1', b"[]", b"a=1"])
def test_edits_that_are_not_json_objects_get_a_4xx(client, session_with_results, body, content_type):
    headers = {} if content_type is None else {"content-type": content_type}
    r = client.post("/api/sessions/demo/edits", content=body, headers=headers)
    assert r.status_code in (400, 422), (r.status_code, r.text)  # FastAPI: a JSON body that is not text is 400
    _one_line_4xx(r, r.status_code)


def test_the_schema_documents_the_422_the_app_sends(client):
    schema = client.get("/openapi.json").json()
    ref = schema["paths"]["/api/sessions/{name}/edits"]["post"]["responses"]["422"]["content"]["application/json"]
    assert ref["schema"]["$ref"].endswith("/ValidationProblem")
    assert schema["components"]["schemas"]["ValidationProblem"]["properties"]["detail"]["type"] == "string"


# --- 7. calibration formats --------------------------------------------------------------------------------


def _write_video(path: Path, frames: int, size: tuple[int, int]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, size)
    for i in range(frames):
        writer.write(np.full((size[1], size[0], 3), 60 * i, np.uint8))
    writer.release()


@pytest.fixture
def pose2sim_folder(tmp_path: Path) -> Path:
    """A session as the Pose2Sim demo ships it: Calib.qca.txt, session.json, videos/ (smaller videos)."""
    root = tmp_path / "upload" / "pose2sim"
    root.mkdir(parents=True)
    shutil.copy(FIXTURES / "pose2sim_multiperson_calib.qca.txt", root / "Calib.qca.txt")
    (root / "session.json").write_text(json.dumps({"frame_rate": 30}))
    for cam in ("cam01", "cam02"):
        _write_video(root / "videos" / f"{cam}.avi", 3, (136, 240))  # 1/8 of its 1088x1920
    return root


def test_sessions_in_other_calibration_formats_upload(client, pose2sim_folder):
    r = client.post(
        "/api/sessions?name=p2s", content=tar_folder(pose2sim_folder), headers={"content-type": "application/gzip"}
    )
    assert r.status_code == 201, r.text
    assert r.json()["calibration_format"] == "qualisys" and r.json()["cameras"] == ["cam01", "cam02"]


# --- 8. sizes ----------------------------------------------------------------------------------------------


def test_a_detection_frame_far_out_is_refused(client, session_folder, sessions_dir):
    det = session_folder / "detections" / "0.json"
    doc = json.loads(det.read_text())
    doc["frames"].append({"frame": 10**12, "people": []})
    det.write_text(json.dumps(doc))
    assert "frames" in _one_line_4xx(_upload(client, session_folder), 422)
    assert not (sessions_dir / "demo").exists()


@pytest.mark.parametrize("size", [[1e12, 1e12, 1e12], [2e5, 1000, 1000], [40000, 40000, 40000]])
def test_an_absurd_capture_space_is_refused(client, session_folder, size):
    meta = json.loads((session_folder / "session.json").read_text())
    meta["space"]["size"] = size
    (session_folder / "session.json").write_text(json.dumps(meta))
    assert "capture space" in _one_line_4xx(_upload(client, session_folder), 422)


def test_the_sessions_folder_has_a_quota(sessions_dir, session_folder):
    data = zip_folder(session_folder)
    unpacked = sum(p.stat().st_size for p in session_folder.rglob("*") if p.is_file())
    with make_client(sessions_dir, max_sessions_bytes=int(unpacked * 2.5)) as client:
        assert _upload(client, session_folder, "a").status_code == 201
        assert _upload(client, session_folder, "b").status_code == 201
        r = client.post("/api/sessions?name=c", content=data, headers=ZIP)
        assert "quota" in _one_line_4xx(r, 413)
        assert not (sessions_dir / "c").exists() and list((sessions_dir / ".incoming").iterdir()) == []
        assert client.delete("/api/sessions/a").status_code == 204
        assert client.post("/api/sessions?name=c", content=data, headers=ZIP).status_code == 201


# --- 9. pictures of frames that do not exist ---------------------------------------------------------------


def test_pictures_of_frames_out_of_range_are_404(client, pose2sim_folder):
    r = client.post("/api/sessions?name=p2s", content=zip_folder(pose2sim_folder), headers=ZIP)
    assert r.status_code == 201
    assert client.get("/api/sessions/p2s/frames/2/views/cam01/image.jpg").status_code == 200
    for frame in (-1, -99, 3, 2**63 - 1, 2**64):
        _one_line_4xx(client.get(f"/api/sessions/p2s/frames/{frame}/views/cam01/image.jpg"), 404)


# --- 10. unknown fields ------------------------------------------------------------------------------------


def test_unknown_edit_fields_are_refused(client, session_with_results, sessions_dir):
    before = client.get("/api/sessions/demo/tracks").json()
    track = before[0]["id"]
    r = client.post("/api/sessions/demo/edits", json={"op": "delete", "track_id": track, "from": 1, "to": 2})
    assert "from" in _one_line_4xx(r, 422)
    assert client.get("/api/sessions/demo/tracks").json() == before
    assert not (sessions_dir / "demo" / "edits.jsonl").exists()


# --- 11. leftovers of a crash ------------------------------------------------------------------------------


def test_run_folders_of_dead_workers_are_removed_at_start(sessions_dir, session_with_results, client):
    session = sessions_dir / "demo"
    dead = 2**22 + 12345  # above Linux's default pid_max: never a live process
    stale = [f".results.run-{dead}-ab12cd34", f"..results.run-{dead}-ab12cd34.tmp-{dead}-0011aabb"]
    for name in stale:
        (session / name).mkdir()
        (session / name / "part").write_bytes(b"x" * 1000)
    with make_client(sessions_dir):
        pass  # the app's start looks
    assert not any((session / n).exists() for n in stale)
    (session / ".results.run-notapid-x").mkdir()
    assert remove_stale_runs(session) == [".results.run-notapid-x"]  # a name without a pid is nobody's
    assert (session / "results" / "tracks.json").is_file()


# --- 12. no server paths -----------------------------------------------------------------------------------


def test_errors_name_no_server_paths(sessions_dir, session_folder):
    with make_client(sessions_dir, runner=BROKEN) as client:
        assert _upload(client, session_folder).status_code == 201
        assert client.post("/api/sessions/demo/run").status_code == 202
        deadline = time.monotonic() + 60
        while client.get("/api/sessions/demo/run").json()["state"] in ("queued", "running"):
            assert time.monotonic() < deadline
            time.sleep(0.1)
        job = client.get("/api/sessions/demo/run").json()
        assert job["state"] == "failed" and "detections/0.json" in job["error"]
        (sessions_dir / "demo" / "calibration.json").write_text("{")  # broken after upload
        listed = client.get("/api/sessions").json()[0]
        assert "calibration.json" in listed["error"]
        for text in (job["error"], listed["error"], client.get("/api/sessions/demo/frames/0").text):
            assert str(sessions_dir) not in text and str(sessions_dir.resolve()) not in text

"""The review API: the queue of a session's corrected tracks, a flag's fix applied through the journal (and
undone), dismissals kept in review.json across a restart, refusals, and the review log of the exports."""

from __future__ import annotations

from pathlib import Path

from fastapi.testclient import TestClient

from ..review_scenes import SWAP_AT, with_errors, write_store
from .conftest import make_client, zip_folder


def _session(client: TestClient, sessions_dir: Path, session_folder: Path) -> str:
    r = client.post(
        "/api/sessions?name=demo", content=zip_folder(session_folder), headers={"content-type": "application/zip"}
    )
    assert r.status_code == 201, r.text
    write_store(sessions_dir / "demo" / "results", with_errors())
    return "demo"


def test_apply_fix_through_the_journal_then_undo(client: TestClient, sessions_dir: Path, session_folder: Path):
    name = _session(client, sessions_dir, session_folder)
    queue = client.get(f"/api/sessions/{name}/review").json()
    top = queue["flags"][0]
    assert (top["kind"], top["first_frame"], top["tracks"], top["status"]) == ("identity", SWAP_AT, [1, 2], "open")
    assert queue["counts"]["open"] == len(queue["flags"])

    def ids_at(frame: int) -> list[int]:
        people = client.get(f"/api/sessions/{name}/frames/{frame}?voxels=0").json()["people"]
        return [p["id"] for p in people]

    before = ids_at(SWAP_AT)
    after = client.post(f"/api/sessions/{name}/review/{top['id']}/apply").json()
    assert ids_at(SWAP_AT) == [{1: 2, 2: 1}.get(i, i) for i in before]
    history = client.get(f"/api/sessions/{name}/edits").json()["entries"]
    assert [e["edit"]["op"] for e in history] == ["swap"]
    assert top["id"] not in [f["id"] for f in after["flags"] if f["status"] == "open"]  # recomputed: fixed

    client.post(f"/api/sessions/{name}/edits/undo")
    again = client.get(f"/api/sessions/{name}/review").json()
    assert next(f for f in again["flags"] if f["id"] == top["id"])["status"] == "open"
    assert ids_at(SWAP_AT) == before


def test_dismissal_survives_a_restart(sessions_dir: Path, session_folder: Path):
    with make_client(sessions_dir) as client:
        name = _session(client, sessions_dir, session_folder)
        ghost = next(f for f in client.get(f"/api/sessions/{name}/review").json()["flags"] if f["kind"] == "ghost")
        out = client.post(f"/api/sessions/{name}/review/{ghost['id']}/dismiss").json()
        assert next(f for f in out["flags"] if f["id"] == ghost["id"])["status"] == "dismissed"
    with make_client(sessions_dir) as client:  # a new app over the same folder
        flags = client.get(f"/api/sessions/{name}/review").json()["flags"]
        assert next(f for f in flags if f["id"] == ghost["id"])["status"] == "dismissed"
        client.post(f"/api/sessions/{name}/review/{ghost['id']}/reopen")
        flags = client.get(f"/api/sessions/{name}/review").json()["flags"]
        assert next(f for f in flags if f["id"] == ghost["id"])["status"] == "open"


def test_refusals_are_one_line(client: TestClient, sessions_dir: Path, session_folder: Path):
    name = _session(client, sessions_dir, session_folder)
    r = client.post(f"/api/sessions/{name}/review/identity:8-9:3/apply")
    assert r.status_code == 404 and "no flag" in r.json()["detail"]
    (sessions_dir / name / "review.json").write_text("{broken")
    r = client.get(f"/api/sessions/{name}/review")
    assert r.status_code == 422 and "review.json" in r.json()["detail"] and "\n" not in r.json()["detail"]
    assert client.get(f"/api/sessions/{name}/tracks").status_code == 200  # the rest keeps serving


def test_exports_carry_the_review_log(client: TestClient, sessions_dir: Path, session_folder: Path):
    name = _session(client, sessions_dir, session_folder)
    flags = client.get(f"/api/sessions/{name}/review").json()["flags"]
    identity = next(f for f in flags if f["kind"] == "identity")
    ghost = next(f for f in flags if f["kind"] == "ghost")
    client.post(f"/api/sessions/{name}/review/{identity['id']}/apply")
    client.post(f"/api/sessions/{name}/review/{ghost['id']}/dismiss")
    log = client.get(f"/api/sessions/{name}/exports/review.json").json()
    status = {f["id"]: f["status"] for f in log["flags"]}
    assert status[identity["id"]] == "applied" and status[ghost["id"]] == "dismissed"
    assert log["counts"]["applied"] == 1 and log["counts"]["dismissed"] == 1

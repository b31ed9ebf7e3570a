"""Frames, tracks, edits and exports over a results store: what the viewer reads, what an edit changes."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from app.synthetic_session import SyntheticScene, write_results
from voxeltrack.camera import project
from voxeltrack.io.results import open_results
from voxeltrack.tracks import tracks_from_json


def test_frame_json_holds_poses_ids_projections_and_occlusion(
    client, session_with_results, sessions_dir, scene: SyntheticScene
):
    body = client.get("/api/sessions/demo/frames/2?voxels=50").json()
    record = open_results(sessions_dir / "demo" / "results").frame(2)
    assert body["frame"] == 2 and body["cameras"] == ["0", "1", "2"]
    assert [p["id"] for p in body["people"]] == [0, 1]
    joints = np.array(body["people"][1]["joints"])
    np.testing.assert_allclose(joints, scene.joints[2, 1], atol=0.01)
    pixels, _ = project(scene.cameras[2], torch.from_numpy(scene.joints[2, 1]))
    np.testing.assert_allclose(np.array(body["people"][1]["views"][2]["joints"], dtype=float), pixels.numpy(), atol=0.1)
    weights = [[v["weight"] for v in p["views"]] for p in body["people"]]
    np.testing.assert_allclose(weights, record.occlusion_weights, atol=1e-3)
    assert len(body["peaks"]) == 2
    vox = body["voxels"]
    assert vox["total"] == 500 and len(vox["positions"]) == 50 == len(vox["values"]) == len(vox["joint"])
    assert min(vox["values"]) >= np.sort(record.voxel_value.astype(float))[-50] - 1e-3  # the highest ones


def test_the_joints_a_track_kept_continuous_are_named_per_person(client, session_with_results):
    from app.frame_view import continued_joints

    linking = {"held": [[3], []], "snapped": [[5, 3], [1]], "despiked": [[], [7]]}  # per row, as track_frame writes
    assert continued_joints(linking, 0) == [3, 5] and continued_joints(linking, 1) == [1, 7]
    assert continued_joints(linking, -1) == [] and continued_joints({"matched": {}}, 0) == []  # no row; older run
    body = client.get("/api/sessions/demo/frames/2?voxels=0").json()
    assert all(p["continued"] == [] for p in body["people"])  # the synthetic run held nothing


def test_frame_outside_the_run_is_404(client, session_with_results):
    r = client.get("/api/sessions/demo/frames/99")
    assert r.status_code == 404 and "no frame 99" in r.json()["detail"]


def test_occlusion_overlay_is_a_mask_sized_png_with_the_tracks_colours(client, session_with_results):
    r = client.get("/api/sessions/demo/frames/0/views/1/occlusion.png")
    assert r.status_code == 200 and r.headers["content-type"] == "image/png"
    image = cv2.imdecode(np.frombuffer(r.content, np.uint8), cv2.IMREAD_UNCHANGED)
    assert image.shape == (60, 80, 4)  # 640 x 480 at 1/8
    assert (image[..., 3] > 0).sum() > 20  # two people in view paint their masks
    assert client.get("/api/sessions/demo/frames/0/views/9/occlusion.png").status_code == 404


def test_tracks_and_frames_carry_the_librarys_track_colours_for_the_page(client, session_with_results):
    from pathlib import Path

    from voxeltrack.overlay import track_hex, track_rgb

    tracks = client.get("/api/sessions/demo/tracks").json()
    people = client.get("/api/sessions/demo/frames/0").json()["people"]
    assert [t["color"] for t in tracks] == [track_hex(t["id"]) for t in tracks]
    assert [p["color"] for p in people] == [track_hex(p["id"]) for p in people]
    assert track_hex(0) == "#{:02x}{:02x}{:02x}".format(*track_rgb(0)) and track_hex(-1) == "#969696"
    page = (Path(__file__).parents[2] / "app" / "static" / "app.js").read_text()
    assert "0.618033988749895" not in page  # the page draws the API's colours, it computes none


def test_view_image_is_404_for_a_session_without_pictures(client, session_with_results):
    r = client.get("/api/sessions/demo/frames/0/views/0/image.jpg")
    assert r.status_code == 404 and "no images or video" in r.json()["detail"]


def test_relabel_changes_ids_in_tracks_frames_and_export(client, session_with_results):
    r = client.post("/api/sessions/demo/edits", json={"op": "relabel", "track_id": 1, "new_id": 42})
    assert r.status_code == 200, r.text
    assert [e["description"] for e in r.json()["entries"]] == ["relabel track 1 as 42 in all frames"]
    assert [t["id"] for t in client.get("/api/sessions/demo/tracks").json()] == [0, 42]
    assert sorted(p["id"] for p in client.get("/api/sessions/demo/frames/3").json()["people"]) == [0, 42]
    r = client.get("/api/sessions/demo/exports/tracks.json")
    assert r.status_code == 200 and "attachment" in r.headers["content-disposition"]
    tracks = tracks_from_json(r.json())
    assert len(tracks) == 4 and all(sorted(ft.ids.tolist()) == [0, 42] for ft in tracks.frames)


def test_edit_giving_two_people_one_id_is_refused_and_not_journaled(client, session_with_results):
    r = client.post("/api/sessions/demo/edits", json={"op": "relabel", "track_id": 1, "new_id": 0})
    assert r.status_code == 409 and "two people id 0" in r.json()["detail"]
    assert client.get("/api/sessions/demo/edits").json()["entries"] == []


def test_malformed_edit_is_422_with_one_line(client, session_with_results):
    r = client.post("/api/sessions/demo/edits", json={"op": "rename", "track_id": 1})
    assert r.status_code == 422 and "\n" not in r.json()["detail"]
    r = client.post("/api/sessions/demo/edits", json={"op": "relabel", "track_id": 1, "new_id": "x"})
    assert r.status_code == 422 and "new_id" in r.json()["detail"]


def test_undo_redo_and_history(client, session_with_results):
    client.post("/api/sessions/demo/edits", json={"op": "swap", "id_a": 0, "id_b": 1, "from_frame": 2})
    client.post("/api/sessions/demo/edits", json={"op": "delete", "track_id": 0, "to_frame": 0})
    frames = lambda f: sorted(p["id"] for p in client.get(f"/api/sessions/demo/frames/{f}").json()["people"])  # noqa: E731
    assert frames(0) == [1] and frames(3) == [0, 1]
    h = client.post("/api/sessions/demo/edits/undo").json()
    assert [e["undone"] for e in h["entries"]] == [False, True] and h["can_redo"]
    assert frames(0) == [0, 1]
    h = client.post("/api/sessions/demo/edits/redo").json()
    assert h["can_undo"] and not h["can_redo"]
    assert frames(0) == [1]
    client.post("/api/sessions/demo/edits/undo")
    client.post("/api/sessions/demo/edits/undo")
    r = client.post("/api/sessions/demo/edits/undo")
    assert r.status_code == 409 and "nothing to undo" in r.json()["detail"]


def test_split_and_merge_round_trip(client, session_with_results):
    r = client.post("/api/sessions/demo/edits", json={"op": "split", "track_id": 1, "at_frame": 2})
    assert r.status_code == 200, r.text
    new_id = r.json()["entries"][-1]["edit"]["new_id"]
    tracks = {t["id"]: t for t in client.get("/api/sessions/demo/tracks").json()}
    assert tracks[1]["last_frame"] == 1 and tracks[new_id]["first_frame"] == 2
    r = client.post("/api/sessions/demo/edits", json={"op": "merge", "keep_id": 1, "other_id": new_id})
    assert r.status_code == 200, r.text
    assert [t["num_frames"] for t in client.get("/api/sessions/demo/tracks").json()] == [4, 4]


def test_edits_and_frames_need_results(client, session_folder):
    from .conftest import zip_folder

    client.post(
        "/api/sessions?name=bare",
        content=zip_folder(session_folder),
        headers={"content-type": "application/zip"},
    )
    for method, url in (
        ("get", "/api/sessions/bare/frames/0"),
        ("get", "/api/sessions/bare/edits"),
        ("get", "/api/sessions/bare/exports/tracks.json"),
    ):
        r = getattr(client, method)(url)
        assert r.status_code == 404 and "no results yet" in r.json()["detail"], (url, r.text)


def test_openapi_lists_every_route_with_models(client):
    schema = client.get("/openapi.json").json()
    paths = schema["paths"]
    for path in (
        "/api/sessions",
        "/api/sessions/{name}",
        "/api/sessions/{name}/run",
        "/api/sessions/{name}/run/events",
        "/api/sessions/{name}/run/cancel",
        "/api/sessions/{name}/frames/{frame}",
        "/api/sessions/{name}/tracks",
        "/api/sessions/{name}/edits",
        "/api/sessions/{name}/edits/undo",
        "/api/sessions/{name}/exports/tracks.json",
        "/api/sessions/{name}/exports/tracks.csv",
        "/api/sessions/{name}/exports/trc.zip",
        "/api/sessions/{name}/exports/keypoints3d.zip",
        "/api/viewer",
    ):
        assert path in paths, path
    names = set(schema["components"]["schemas"])
    assert {"FrameOut", "SessionDetail", "JobOut", "HistoryOut", "RelabelIn", "SwapIn", "Problem"} <= names
    assert "multipart/form-data" in paths["/api/sessions"]["post"]["requestBody"]["content"]


def test_csv_trc_and_keypoints3d_exports_carry_the_edit(client, session_with_results, sessions_dir, tmp_path):
    import io
    import zipfile

    from voxeltrack.io.export import read_csv, read_easymocap, read_trc_folder

    client.post("/api/sessions/demo/edits", json={"op": "relabel", "track_id": 1, "new_id": 42})
    r = client.get("/api/sessions/demo/exports/tracks.csv")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/csv")
    (tmp_path / "t.csv").write_bytes(r.content)
    assert set(read_csv(tmp_path / "t.csv").ids.tolist()) == {0, 42}
    for kind, reader in (("trc.zip", read_trc_folder), ("keypoints3d.zip", read_easymocap)):
        r = client.get(f"/api/sessions/demo/exports/{kind}")
        assert r.status_code == 200 and r.headers["content-type"] == "application/zip", r.text
        with zipfile.ZipFile(io.BytesIO(r.content)) as zf:
            zf.extractall(tmp_path / kind)
        (folder,) = (tmp_path / kind).iterdir()
        assert set(reader(folder).ids.tolist()) == {0, 42}, kind
    assert list((sessions_dir / ".incoming").iterdir()) == []  # the scratch folders are gone


def _with_pictures(folder, scene, kind: str) -> None:
    """Give the session a picture of every view at every frame: a PNG folder or an MJPG video per camera."""
    T = scene.joints.shape[0]
    for v, cam in enumerate(scene.cameras):
        w, h = cam.image_size
        frames = [np.full((h, w, 3), 40 * t + 20 * v, np.uint8) for t in range(T)]
        if kind == "images":
            (folder / "images" / cam.name).mkdir(parents=True)
            for t, image in enumerate(frames):
                cv2.imwrite(str(folder / "images" / cam.name / f"{t:06d}.png"), image)
        else:
            (folder / "videos").mkdir(exist_ok=True)
            out = cv2.VideoWriter(
                str(folder / "videos" / f"{cam.name}.avi"), cv2.VideoWriter_fourcc(*"MJPG"), 25, (w, h)
            )
            for image in frames:
                out.write(image)
            out.release()


@pytest.mark.parametrize("kind", ["images", "videos"])
def test_view_pictures_come_from_images_or_videos_downscaled(client, session_folder, sessions_dir, scene, kind):
    from .conftest import zip_folder

    _with_pictures(session_folder, scene, kind)
    r = client.post(
        "/api/sessions?name=pics", content=zip_folder(session_folder), headers={"content-type": "application/zip"}
    )
    assert r.status_code == 201, r.text
    assert r.json()["has_images"] is True
    write_results(sessions_dir / "pics" / "results", scene, session="pics", voxels=100)
    for frame in (3, 1, 2):  # out of order: the video reader seeks
        r = client.get(f"/api/sessions/pics/frames/{frame}/views/1/image.jpg?width=160")
        assert r.status_code == 200 and r.headers["content-type"] == "image/jpeg"
        image = cv2.imdecode(np.frombuffer(r.content, np.uint8), cv2.IMREAD_COLOR)
        assert image.shape == (120, 160, 3)
        assert abs(float(image.mean()) - (40 * frame + 20)) < 6  # the right frame of the right camera
    assert client.get("/api/sessions/pics/frames/9/views/1/image.jpg").status_code == 404


def test_exports_smooth_the_tracks_where_asked_and_refuse_a_cut_off_the_frame_rate_cannot_carry(
    client, session_with_results
):
    raw = tracks_from_json(client.get("/api/sessions/demo/exports/tracks.json").json())
    r = client.get("/api/sessions/demo/exports/tracks.json?smooth=4")
    assert r.status_code == 200, r.text
    smoothed = tracks_from_json(r.json())
    assert [ft.ids.tolist() for ft in smoothed.frames] == [ft.ids.tolist() for ft in raw.frames]
    moved = max(float(np.abs(a.joints - b.joints).max()) for a, b in zip(raw.frames, smoothed.frames, strict=True))
    assert moved > 0.1
    assert client.get("/api/sessions/demo/exports/tracks.csv?smooth=4").status_code == 200
    again = tracks_from_json(client.get("/api/sessions/demo/exports/tracks.json").json())
    assert all(np.array_equal(a.joints, b.joints) for a, b in zip(raw.frames, again.frames, strict=True))
    for bad in ("1000", "0", "x"):
        r = client.get(f"/api/sessions/demo/exports/trc.zip?smooth={bad}")
        assert r.status_code == 422 and "\n" not in r.json()["detail"], (bad, r.text)
    assert "half the frame rate" in client.get("/api/sessions/demo/exports/tracks.json?smooth=1000").json()["detail"]

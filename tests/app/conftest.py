"""Fixtures of the app's tests: a fresh app over a temporary sessions folder, and synthetic sessions."""

from __future__ import annotations

import io
import tarfile
import zipfile
from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from app.main import create_app
from app.settings import Settings
from app.synthetic_session import SyntheticScene, make_walking_scene, write_results, write_session


@pytest.fixture(scope="session")
def scene() -> SyntheticScene:
    return make_walking_scene(views=3, people=2, frames=4)


@pytest.fixture
def sessions_dir(tmp_path: Path) -> Path:
    return tmp_path / "sessions"


TOKEN = "test-token-0123456789"


def make_client(sessions_dir: Path, **settings) -> TestClient:
    """A client of a fresh app that sends the app's token, as the page does, to a localhost Host."""
    settings.setdefault("viser_port", None)
    settings.setdefault("token", TOKEN)
    return TestClient(
        create_app(Settings(sessions_dir=sessions_dir, **settings)),
        base_url="http://127.0.0.1",
        headers={"Authorization": f"Bearer {settings['token']}"},
    )


@pytest.fixture
def client(sessions_dir: Path) -> Iterator[TestClient]:
    with make_client(sessions_dir) as c:
        yield c


@pytest.fixture
def session_folder(tmp_path: Path, scene: SyntheticScene) -> Path:
    """A session folder outside the sessions folder, as a user has it before uploading."""
    return write_session(tmp_path / "upload" / "demo", scene)


def zip_folder(folder: Path, *, top: bool = True) -> bytes:
    """The folder as a zip; ``top``: members under the folder's name, as ``zip -r demo.zip demo/`` makes."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zf:
        for path in sorted(folder.rglob("*")):
            if path.is_file():
                zf.write(path, path.relative_to(folder.parent if top else folder))
    return buf.getvalue()


def tar_folder(folder: Path, mode: str = "w:gz") -> bytes:
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode=mode) as tf:
        tf.add(folder, arcname=folder.name)
    return buf.getvalue()


@pytest.fixture
def session_with_results(client: TestClient, sessions_dir: Path, session_folder: Path, scene: SyntheticScene) -> str:
    """Session "demo" uploaded, with a results store as a run writes it (the synthetic ground truth)."""
    r = client.post(
        "/api/sessions?name=demo",
        content=zip_folder(session_folder),
        headers={"content-type": "application/zip"},
    )
    assert r.status_code == 201, r.text
    write_results(sessions_dir / "demo" / "results", scene, session="demo", voxels=500)
    return "demo"


def tree(root: Path) -> set[str]:
    """Every path under ``root``, relative (to compare what an upload wrote)."""
    return {str(p.relative_to(root)) for p in root.rglob("*")} if root.exists() else set()


@pytest.fixture(scope="session")
def pipeline_weights(tmp_path_factory) -> Path | None:
    """3D weights for the real pipeline: None (the shipped ones) when they are there, else untrained ones."""
    from voxeltrack.paths import WEIGHTS_DIR

    if (WEIGHTS_DIR / "voxeltrack3d.pt").is_file():
        return None
    import torch

    from voxeltrack.arn import ARN
    from voxeltrack.jen import JEN
    from voxeltrack.training.train import TrainConfig, save_weights

    torch.manual_seed(0)
    cfg = TrainConfig()
    path = tmp_path_factory.mktemp("weights") / "untrained.pt"
    save_weights(path, JEN(cfg.jen), ARN(cfg.arn), cfg, {"untrained": True})
    return path


@pytest.fixture
def real_pipeline(pipeline_weights, monkeypatch) -> str:
    """The runner spec of the real pipeline (the worker inherits the weights' path from the environment)."""
    if pipeline_weights is not None:
        monkeypatch.setenv("VOXELTRACK_TEST_WEIGHTS", str(pipeline_weights))
    return "tests.app.runners:pipeline"

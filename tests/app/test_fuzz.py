"""A schema-driven fuzz pass (schemathesis) against the running app on loopback: no 500s, no responses that
break the schema, no aborted connections. Bounded in examples and time so that it fits the suite."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import httpx

from app.synthetic_session import write_results

from .conftest import TOKEN, zip_folder
from .live_server import live_server

QUICK = "tests.app.runners:quick"
SCHEMATHESIS = Path(sys.executable).with_name("schemathesis")
CHECKS = "not_a_server_error,response_schema_conformance,content_type_conformance,response_headers_conformance"


def test_fuzzing_the_api_finds_no_server_errors_or_schema_violations(tmp_path: Path, session_folder: Path, scene):
    sessions = tmp_path / "sessions"
    with live_server(sessions, viser_port=None, runner=QUICK, token=TOKEN) as (base, _state):
        auth = {"Authorization": f"Bearer {TOKEN}"}
        r = httpx.post(
            f"{base}/api/sessions?name=demo",
            content=zip_folder(session_folder),
            headers={**auth, "content-type": "application/zip"},
        )
        assert r.status_code == 201, r.text
        write_results(sessions / "demo" / "results", scene, session="demo", voxels=200)
        run = subprocess.run(
            [
                str(SCHEMATHESIS),
                "run",
                f"{base}/openapi.json",
                "--header",
                f"Authorization: Bearer {TOKEN}",
                "--checks",
                CHECKS,
                "--max-examples",
                "12",
                "--max-time",
                "45",
                "--workers",
                "1",
                "--seed",
                "1",
                "--request-timeout",
                "20",
                "--suppress-health-check",
                "all",
                "--report-dir",
                str(tmp_path / "report"),
            ],
            capture_output=True,
            text=True,
            timeout=240,
            cwd=tmp_path,
        )
    print(run.stdout[-3000:])
    assert run.returncode == 0, run.stdout[-6000:] + run.stderr[-2000:]

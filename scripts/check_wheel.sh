#!/usr/bin/env bash
# The wheel as a user gets it: build it, install it into a fresh environment and, from outside the repository,
# run a small synthetic session and load the app's page. The fresh environment takes its dependencies from
# .venv (a .pth line), so nothing is downloaded and torch stays the pinned CPU build.
set -euo pipefail
cd "$(dirname "$0")/.."
unset PYTHONPATH  # the installed wheel, not a checkout, must be what runs
work=$(mktemp -d)
server=
cleanup() {
  if [ -n "$server" ]; then kill "$server" 2>/dev/null || true; wait "$server" 2>/dev/null || true; fi
  rm -rf "$work"
}
trap cleanup EXIT

.venv/bin/python -m pip wheel --quiet --no-deps --no-build-isolation --wheel-dir "$work/dist" . >"$work/build.log" 2>&1 \
  || { cat "$work/build.log"; exit 1; }
rm -rf build  # setuptools' staging folder in the checkout
.venv/bin/python -m venv "$work/venv"
deps=$(.venv/bin/python -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')
own=$("$work/venv/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')
echo "$deps" > "$own/voxeltrack-deps.pth"
"$work/venv/bin/python" -m pip install --quiet --no-deps --no-index "$work"/dist/voxeltrack-*.whl

cd "$work"
py="$work/venv/bin/python"
"$py" - <<'PY'
import sys
from pathlib import Path

import app, voxeltrack
from voxeltrack.demo import write_synthetic_session
from voxeltrack.paths import DEFAULT_WEIGHTS

prefix = Path(sys.prefix)
for module in (voxeltrack, app):
    assert prefix in Path(module.__file__).parents, f"{module.__name__} imported from {module.__file__}"
assert DEFAULT_WEIGHTS.is_file(), f"the wheel lacks the shipped weights ({DEFAULT_WEIGHTS})"
write_synthetic_session(Path("sessions") / "small", num_frames=4, num_people=2, seed=3)
PY
"$work/venv/bin/voxeltrack-app" --help >/dev/null  # the app's own console script
"$work/venv/bin/voxeltrack" run sessions/small >/dev/null 2>run.log || { cat run.log; exit 1; }
test -s sessions/small/results/tracks.json

read -r port viser_port < <("$py" -c '
import socket
socks = [socket.socket() for _ in range(2)]
for s in socks: s.bind(("127.0.0.1", 0))
print(*(s.getsockname()[1] for s in socks))')
export VOXELTRACK_TOKEN=wheel-check
"$work/venv/bin/voxeltrack" serve --port "$port" --viser-port "$viser_port" --sessions sessions >serve.log 2>&1 &
server=$!
"$py" - "$port" <<'PY' || { cat serve.log; exit 1; }
import json, sys, time, urllib.request

base = f"http://127.0.0.1:{sys.argv[1]}"
deadline = time.monotonic() + 60
while True:
    try:
        urllib.request.urlopen(f"{base}/healthz", timeout=2).read()
        break
    except OSError:
        if time.monotonic() > deadline:
            raise SystemExit("the installed app did not start within 60 s")
        time.sleep(0.5)
page = urllib.request.urlopen(f"{base}/?token=wheel-check").read().decode()
assert "app.js" in page, "the page does not load its script"
script = urllib.request.urlopen(f"{base}/static/app.js").read()
assert script, "the page's script is empty"
request = urllib.request.Request(f"{base}/api/sessions", headers={"Authorization": "Bearer wheel-check"})
names = [s["name"] for s in json.loads(urllib.request.urlopen(request).read())]
assert "small" in names, f"the app lists {names}"
print(f"wheel check: installed voxeltrack ran a session and served the page ({len(script)} B of app.js)")
PY

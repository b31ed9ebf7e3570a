#!/usr/bin/env bash
# What the end-to-end browser tests need: Debian's Chromium (Playwright drives it through
# executable_path=/usr/bin/chromium and never downloads a browser of its own). Idempotent: a no-op, in well
# under a second, when Chromium is already installed.
set -euo pipefail
export PLAYWRIGHT_SKIP_BROWSER_DOWNLOAD=1
if ! command -v chromium >/dev/null 2>&1; then
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq
  apt-get install -y -qq --no-install-recommends chromium >/dev/null
fi
chromium --version >/dev/null 2>&1  # (the Debian wrapper prints a harmless shell warning on some machines)

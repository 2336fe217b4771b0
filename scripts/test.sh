#!/usr/bin/env bash
# Installs what the tests need on a fresh machine (the versions of constraints.txt, in .venv) and runs the whole
# suite. Extra arguments go to pytest.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/venv.sh test
# Debian's Chromium for the browser tests (Playwright drives it by path; it never downloads a browser).
if [ ! -x /usr/bin/chromium ]; then
  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null
fi
exec python -m pytest "$@"

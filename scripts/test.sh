#!/usr/bin/env bash
# Installs what the tests need on a fresh machine and runs the whole suite. Extra arguments go to pytest.
set -euo pipefail
cd "$(dirname "$0")/.."
python3 -m pip install --quiet --disable-pip-version-check -e '.[test]'
# Debian's Chromium for the browser tests (Playwright drives it by path; it never downloads a browser).
if [ ! -x /usr/bin/chromium ]; then
  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null
fi
exec python3 -m pytest "$@"

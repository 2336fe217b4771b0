#!/usr/bin/env bash
# Refreshes constraints.txt: resolves pyproject.toml's ranges (test extra included) to today's newest releases in a
# throw-away virtual environment and freezes them. Run the suite on the result before committing it.
set -euo pipefail
cd "$(dirname "$0")/.."
scratch="$(mktemp -d)"
trap 'rm -rf "$scratch"' EXIT
python3 -m venv "$scratch/venv"
"$scratch/venv/bin/python" -m pip install --quiet --disable-pip-version-check -e ".[test]"
{
  echo "# Versions CI tested: pip constraints for scripts/venv.sh (pip install -c constraints.txt)."
  echo "# Refreshed $(date -u +%Y-%m-%d) by 'bash scripts/lock.sh' with $("$scratch/venv/bin/python" -V) on $(uname -sm)."
  "$scratch/venv/bin/python" -m pip freeze --exclude-editable --disable-pip-version-check
} > constraints.txt
echo "constraints.txt: $(grep -vc '^#' constraints.txt) packages"

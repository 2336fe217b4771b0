#!/usr/bin/env bash
# Installs hmcl (the versions of constraints.txt, in .venv) and serves the dashboard on the simulated rig with the
# embedded database in ./data. Extra arguments go to `hmcl serve`.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/venv.sh
exec hmcl serve --driver sim --data-dir data "$@"

#!/usr/bin/env bash
# Sourced by serve.sh and test.sh: makes (or brings up to date) the project's virtual environment from the repo's own
# files: pyproject.toml for what is needed, constraints.txt for the versions CI tested. $1: extras, e.g. "test".
# HMCL_VENV: where the environment lives (default .venv in the repo).
HMCL_VENV="${HMCL_VENV:-$PWD/.venv}"
if [ ! -x "$HMCL_VENV/bin/python" ]; then
  python3 -m venv "$HMCL_VENV"
fi
"$HMCL_VENV/bin/python" -m pip install --quiet --disable-pip-version-check -c constraints.txt -e ".${1:+[$1]}"
export PATH="$HMCL_VENV/bin:$PATH"

#!/usr/bin/env bash
# Makes (or reuses) a tests' Python venv and prints its python's path: the
# one of requirements file $1, by default scripts/requirements-tensorboard.txt
# (scripts/requirements-python.txt is the Python package's). A venv lives
# outside the clone, keyed by a hash of its file, so a changed pin gets a new
# venv and clones share one: ${XDG_CACHE_HOME:-$HOME/.cache}/gridnav/venv-<hash>.
# pip's output goes to stderr; stdout is only the path.
set -euo pipefail
cd "$(dirname "$0")/.."
req=${1:-scripts/requirements-tensorboard.txt}
hash=$(sha256sum "$req" | cut -c1-16)
venv="${XDG_CACHE_HOME:-$HOME/.cache}/gridnav/venv-$hash"
py="$venv/bin/python"
# A venv is used only once its install finished (the marker), so an
# interrupted install is redone rather than half used.
if [ ! -f "$venv/.installed" ]; then
  rm -rf "$venv"
  python="${PYTHON:-python3}"
  # Debian's python3 makes venvs only with python3-venv installed.
  if ! "$python" -c 'import ensurepip' 2>/dev/null; then
    SUDO=""
    if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi
    $SUDO apt-get update -qq >&2
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq python3-venv >&2
  fi
  mkdir -p "$(dirname "$venv")"
  "$python" -m venv "$venv" >&2
  "$py" -m pip install --quiet --disable-pip-version-check -r "$req" >&2
  touch "$venv/.installed"
fi
echo "$py"

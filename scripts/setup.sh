#!/usr/bin/env bash
# One-time set-up, run by `make demo`, `make test` and `make bench`: the Debian package
# Open3D's wheel needs, a virtual environment at .venv/ and the pinned Python packages.
set -euo pipefail
cd "$(dirname "$0")/.."

PYTHON=${PYTHON:-}
if [ -z "$PYTHON" ]; then
  for cand in python3.11 python3; do
    if command -v "$cand" >/dev/null 2>&1 && "$cand" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))'; then
      PYTHON=$cand; break
    fi
  done
fi
if [ -z "$PYTHON" ]; then
  echo "setup: cadless needs Python 3.11 (python3.11 or python3 must be 3.11)" >&2
  exit 1
fi

# Open3D's wheel links libusb-1.0 (Debian package libusb-1.0-0).
if ! ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then
  echo "setup: installing libusb-1.0-0 (needed by Open3D)"
  SUDO=""; [ "$(id -u)" -eq 0 ] || SUDO="sudo"
  $SUDO apt-get update -qq
  $SUDO env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libusb-1.0-0 >/dev/null
fi

# Headless Chromium renders report.html in the browser test.
if [ ! -x /usr/bin/chromium ]; then
  echo "setup: installing chromium (the report's browser test)"
  SUDO=""; [ "$(id -u)" -eq 0 ] || SUDO="sudo"
  $SUDO apt-get update -qq
  $SUDO env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null
fi

if [ ! -x .venv/bin/python ]; then
  echo "setup: creating .venv with $PYTHON"
  "$PYTHON" -m venv .venv
fi
echo "setup: installing cadless and its pinned dependencies into .venv"
.venv/bin/python -m pip install -q --disable-pip-version-check -e '.[test]' 2>&1 \
  | grep -v "^WARNING: Location" || true
.venv/bin/python -c 'import open3d, cadless' || { echo "setup: import check failed" >&2; exit 1; }
# Byte-compile cadless once: start-up time counts in every run (PYTHONDONTWRITEBYTECODE may be set).
.venv/bin/python -m compileall -q src/cadless >/dev/null || true
touch .venv/.installed

#!/usr/bin/env bash
# Create the separate virtualenv for the Open3D 0.19 baseline (bench/baseline_o3d019.py).
#
# Idempotent: does nothing if .venv-o3d019 already imports open3d.
# Why a separate env: Open3D 0.20's legacy ScalableTSDFVolume silently produces an empty
# volume (see docs/field notes), so the "tutorial" baseline runs on open3d==0.19.0, while
# the product itself uses its own .venv.
#
# Usage (from anywhere):  bash bench/setup_baseline_env.sh
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="$ROOT/.venv-o3d019"
PY="${PYTHON:-python3}"

if [ -x "$VENV/bin/python" ] && "$VENV/bin/python" -c 'import open3d' >/dev/null 2>&1; then
    echo "baseline env ready: $VENV (open3d $("$VENV/bin/python" -c 'import open3d; print(open3d.__version__)'))"
    exit 0
fi

# Open3D's wheel links against libusb-1.0 (Debian package libusb-1.0-0).
if ! ldconfig -p 2>/dev/null | grep -q 'libusb-1.0'; then
    SUDO=""
    if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi
    $SUDO apt-get update
    $SUDO apt-get install -y libusb-1.0-0
fi

if [ ! -x "$VENV/bin/python" ]; then
    "$PY" -m venv "$VENV"
fi

"$VENV/bin/python" -m pip install --upgrade pip
"$VENV/bin/python" -m pip install "open3d==0.19.0"

"$VENV/bin/python" -c 'import open3d, numpy; print("baseline env ready:", open3d.__version__, "numpy", numpy.__version__)'

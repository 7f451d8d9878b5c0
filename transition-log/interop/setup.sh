#!/usr/bin/env bash
# Creates (once) the Python environment the interop tests use: the official MCAP Python
# library and its ROS 2 (ros2msg/CDR) support, both from PyPI. Idempotent: a second run only
# checks that the environment imports.
#   Location: $MPCNAV_PY_MCAP, default ~/.cache/mpcnav/py-mcap
set -euo pipefail

VENV="${MPCNAV_PY_MCAP:-$HOME/.cache/mpcnav/py-mcap}"
PACKAGES=(mcap==1.6.0 mcap-ros2-support==0.6.0 zstandard lz4)

if [[ -x "$VENV/bin/python" ]] && "$VENV/bin/python" -c "import mcap.reader, mcap_ros2.decoder, mcap_ros2.writer" 2>/dev/null; then
    echo "py-mcap venv ready at $VENV"
    exit 0
fi

PYTHON="${PYTHON:-python3}"
command -v "$PYTHON" >/dev/null || { echo "error: $PYTHON not found; install python3 and python3-venv" >&2; exit 1; }
mkdir -p "$(dirname "$VENV")"
"$PYTHON" -m venv "$VENV"
"$VENV/bin/python" -m pip install --quiet --disable-pip-version-check "${PACKAGES[@]}"
"$VENV/bin/python" -c "import mcap.reader, mcap_ros2.decoder, mcap_ros2.writer"
echo "py-mcap venv ready at $VENV"

#!/usr/bin/env bash
# Installs what the web operator-page browser test needs: Debian's chromium (apt-get) and the Python
# playwright package in the active venv. Idempotent: quiet and instant when both are already present.
set -euo pipefail
PYTHON="${PYTHON:-python3}"
if [ -n "${VIRTUAL_ENV:-}" ] && [ -x "$VIRTUAL_ENV/bin/python" ]; then PYTHON="$VIRTUAL_ENV/bin/python"; fi

if [ ! -x /usr/bin/chromium ]; then
    if ! command -v apt-get >/dev/null 2>&1; then
        echo "install_browser: /usr/bin/chromium is missing and apt-get is not available" >&2
        exit 1
    fi
    SUDO=""
    if [ "$(id -u)" != "0" ] && command -v sudo >/dev/null 2>&1; then SUDO="sudo"; fi
    export DEBIAN_FRONTEND=noninteractive
    $SUDO apt-get update -qq >/dev/null || echo "install_browser: apt-get update reported errors; trying the install anyway" >&2
    $SUDO apt-get install -y -qq --no-install-recommends chromium fonts-liberation >/dev/null
fi

if ! "$PYTHON" -c "import playwright" >/dev/null 2>&1; then
    # Only the Python package: its bundled driver drives the system chromium, so no browser download.
    "$PYTHON" -m pip install -q playwright
fi

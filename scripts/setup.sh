#!/usr/bin/env bash
# Create .venv and install rescue-ctl with its test extras.
# torch comes first, pinned to the CPU build on this machine's disk, so that
# pip never pulls a multi-GB CUDA build to satisfy the project's range.
set -euo pipefail
cd "$(dirname "$0")/.."
# The browser test (tests/test_viewer.py) drives the system Chromium through Playwright; it skips
# without one, so a failed install here is not fatal. Never `playwright install` (its own browser).
if ! command -v chromium >/dev/null 2>&1 && command -v apt-get >/dev/null 2>&1; then
    sudo_=""; [ "$(id -u)" -ne 0 ] && command -v sudo >/dev/null 2>&1 && sudo_="sudo -n"
    { $sudo_ apt-get update -qq && DEBIAN_FRONTEND=noninteractive $sudo_ apt-get install -y -qq chromium; } \
        >/dev/null 2>&1 || echo "setup: chromium not installed (tests/test_viewer.py will skip)" >&2
fi
python3 -m venv .venv
.venv/bin/python -m pip install -q torch==2.13.0
.venv/bin/python -m pip install -q -e '.[test]'
echo "rescue-ctl installed in $(pwd)/.venv"

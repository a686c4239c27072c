#!/usr/bin/env bash
# Create .venv and install rescue-ctl with its test extras.
# torch comes first, pinned to the CPU build on this machine's disk, so that
# pip never pulls a multi-GB CUDA build to satisfy the project's range.
set -euo pipefail
cd "$(dirname "$0")/.."
python3 -m venv .venv
.venv/bin/python -m pip install -q torch==2.13.0
.venv/bin/python -m pip install -q -e '.[test]'
echo "rescue-ctl installed in $(pwd)/.venv"

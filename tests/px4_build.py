"""Where the PX4 tests find a PX4 SITL build: $RESCUE_PX4_DIR, then ../shared/px4-sitl beside the clone."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "px4-sitl"


def px4_build() -> Path:
    """The build's folder, or a skip naming what is missing."""
    from sitl.px4 import Px4Error, resolve_build

    candidates = [os.environ["RESCUE_PX4_DIR"]] if os.environ.get("RESCUE_PX4_DIR") else []
    candidates.append(str(SHARED))
    for c in candidates:
        try:
            return resolve_build(c)
        except Px4Error:
            continue
    pytest.skip(f"no PX4 SITL build (bin/px4, etc/): set $RESCUE_PX4_DIR or provide {SHARED}")

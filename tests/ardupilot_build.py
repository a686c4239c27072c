"""Where the ArduPilot tests find an ArduCopter SITL build: $RESCUE_ARDUPILOT_DIR, then
../shared/ardupilot-sitl beside the clone."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "ardupilot-sitl"


def ardupilot_build() -> Path:
    """The build's folder, or a skip naming what is missing."""
    from sitl.ardupilot import ArduPilotError, resolve_build

    candidates = [os.environ["RESCUE_ARDUPILOT_DIR"]] if os.environ.get("RESCUE_ARDUPILOT_DIR") else []
    candidates.append(str(SHARED))
    for c in candidates:
        try:
            return resolve_build(c)
        except ArduPilotError:
            continue
    pytest.skip(
        f"no ArduCopter SITL build (bin/arducopter, params/copter.parm): set $RESCUE_ARDUPILOT_DIR or provide {SHARED}"
    )

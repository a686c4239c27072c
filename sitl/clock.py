"""The SITL's simulated clock: sim time = wall time x speed-up, advanced by the physics thread."""

from __future__ import annotations

import math


class SimClock:
    """Simulated time, advanced by the physics thread: sim = wall x speedup."""

    def __init__(self, speedup: float = 1.0):
        if not (speedup > 0 and math.isfinite(speedup)):
            raise ValueError(f"speedup must be a positive number, got {speedup!r}")
        self.speedup = float(speedup)
        self.time = 0.0  # sim seconds since start

    def advance(self, dt: float) -> None:
        self.time += dt

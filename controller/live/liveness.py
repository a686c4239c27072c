"""Which peers are lost: a link's own silence, judged against the other links and this process's stalls.

A busy machine stalls whole processes. When the controller is stopped (SIGSTOP, a
swapped-out page, a CPU-starved host), every link falls silent at once, and when
it resumes the relay thread reads the frames that queued in the sockets meanwhile.
Neither is a loss. So a UAV is lost only when

- it has been silent for `lost_after_s` while another link was heard (its silence
  measured against the freshest link, not against the wall clock), and
- this process has been awake for `lost_after_s` since its last stall (so the relay
  has had the time to read what queued up during the stall).

Every peer silent at once while this process is awake is a different failure: the
SITL (or the network) is gone. `dead_after_s` of that ends the run.

A stall is a gap longer than `stall_s` between two ticks of a clock thread, or
between two checks: both stop when the process stops, and the first to resume
notices the gap.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from typing import Callable, Sequence

LOST_AFTER_S = 1.5  # wall: a UAV silent this long, while others are heard, is lost
DEAD_AFTER_S = 4.0  # wall: every peer silent this long, with this process awake, ends the run
STALL_S = 0.5  # wall: a gap this long between two ticks of this process is a stall


@dataclass(frozen=True)
class LossSettings:
    """The thresholds of loss detection (documented in docs/mavlink.md, "Loss detection")."""

    lost_after_s: float = LOST_AFTER_S
    dead_after_s: float = DEAD_AFTER_S
    stall_s: float = STALL_S


class StallClock:
    """When this process last resumed from a stall (`awake_since`, monotonic seconds).

    A daemon thread ticks every `tick_s`; a tick that comes more than `stall_s` late
    marks a stall. `note()` lets a periodic caller report its own gaps too.
    """

    def __init__(self, stall_s: float = STALL_S, tick_s: float = 0.1, clock: Callable[[], float] = time.monotonic):
        self.stall_s = stall_s
        self.tick_s = tick_s
        self.clock = clock
        self.awake_since = clock()
        self.stalls = 0
        self._last = self.awake_since
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="stall-clock", daemon=True)

    def start(self) -> "StallClock":
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()

    def note(self) -> float:
        """Record a tick now; returns `awake_since`."""
        now = self.clock()
        with self._lock:
            if now - self._last > self.stall_s:
                self.awake_since = now
                self.stalls += 1
            self._last = max(self._last, now)
            return self.awake_since

    def _run(self) -> None:
        while not self._stop.wait(self.tick_s):
            self.note()


def silent_uavs(
    last_rx: Sequence[float],
    others_rx: Sequence[float],
    alive: Sequence[bool],
    now: float,
    awake_since: float,
    lost_after_s: float,
) -> list[tuple[int, float]]:
    """(index, seconds silent) of the alive UAVs that are lost by the rules of the module docstring.

    last_rx: each UAV link's last frame (monotonic s, 0 = never heard: not judged);
    others_rx: the other links' (the GER gateway's, the airship's).
    """
    heard = [t for t in (*last_rx, *others_rx) if t > 0]
    if not heard:
        return []
    freshest = max(heard)
    out = []
    for i, t in enumerate(last_rx):
        if not alive[i] or t <= 0:
            continue
        if freshest - t > lost_after_s and now - max(t, awake_since) > lost_after_s:
            out.append((i, now - t))
    return out


def all_silent(last_rx: Sequence[float], now: float, awake_since: float, dead_after_s: float) -> bool:
    """Every link that was ever heard has been silent `dead_after_s`, with this process awake that long."""
    heard = [t for t in last_rx if t > 0]
    return bool(heard) and now - max(max(heard), awake_since) > dead_after_s

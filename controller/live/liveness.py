"""Which peers are lost: a link's own silence, judged against the other links, the peer's own clock and
this process's stalls.

A busy machine slows programs down; it must never make one of them lost. Three programs share the
cores here: the controller, the SITL (or PX4) and whatever else runs. So a UAV is lost only when

- it has been silent for `lost_after_s` of wall time while another link was heard (its silence
  measured against the freshest link, not against the wall clock: a stalled relay is no loss);
- its peer went on meanwhile: the SITL's clock, as the other links report it, advanced by
  `lost_after_s` of its own time at its usual pace (`peer_seconds`). A SITL that a loaded machine
  starves runs slower, and its silent UAV is judged in that slower time; a SITL stopped whole
  (SIGSTOP) loses nobody;
- this process has been awake for `lost_after_s` since its last stall (so the relay has had the
  time to read what queued up during the stall).

`lost_after_s` is 5 s: about five missed heartbeats at MAVLink's 1 Hz, as MAVLink's heartbeat
rule has it and as ArduPilot's GCS failsafe (FS_GCS_TIMEOUT, 5 s) and PX4's (COM_DL_LOSS_T, 10 s)
judge their ground stations; never less than a few seconds of wall time, however fast the SITL runs.

Every peer silent at once while this process is awake is a different failure: the SITL (or the
network) is gone. `dead_after_s` of that ends the run.

A stall is a gap longer than `stall_s` between two ticks of a clock thread, or between two
checks: both stop when the process stops, and the first to resume notices the gap.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass
from typing import Callable, Sequence

LOST_AFTER_S = 5.0  # wall and peer time: a UAV silent this long, while others are heard, is lost
DEAD_AFTER_S = 6.0  # wall: every peer silent this long, with this process awake, ends the run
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


def peer_seconds(clock_ms: float, clock_at_ms: Sequence[float], pace: float) -> list[float] | None:
    """How much of the peer's own time each UAV has been silent for: the peer clock's advance since
    the UAV's last frame (`clock_at_ms`, the clock then; `clock_ms`, now), in seconds at the
    clock's usual pace (`pace`, simulated seconds per wall second). None while the pace is unknown."""
    if not (pace > 0 and math.isfinite(pace)):
        return None
    return [(clock_ms - at) / 1000.0 / pace for at in clock_at_ms]


class PeerClock:
    """The SITL's clock as its frames carry it (the GER gateway's RESCUE_SLOT_STATUS time_boot_ms),
    where it stood at each UAV link's last frame, and its usual pace: simulated seconds per wall
    second since it was first heard."""

    def __init__(self, links: int):
        self.at_rx: list[float | None] = [None] * links
        self._seen = [0.0] * links
        self._start: tuple[float, float] | None = None

    def silences(self, now: float, clock_ms: float | None, last_rx: Sequence[float]) -> list[float] | None:
        """Each UAV's silence in the SITL's own time (`peer_seconds`), or None before the clock is known."""
        if clock_ms is None:
            return None
        if self._start is None:
            self._start = (now, clock_ms)
        for i, t in enumerate(last_rx):
            if t != self._seen[i] or self.at_rx[i] is None:
                self._seen[i], self.at_rx[i] = t, clock_ms
        wall = now - self._start[0]
        pace = (clock_ms - self._start[1]) / 1000.0 / wall if wall > 0 else math.nan
        return peer_seconds(clock_ms, self.at_rx, pace)


def silent_uavs(
    last_rx: Sequence[float],
    others_rx: Sequence[float],
    alive: Sequence[bool],
    now: float,
    awake_since: float,
    lost_after_s: float,
    peer_s: Sequence[float] | None = None,
) -> list[tuple[int, float]]:
    """(index, seconds silent) of the alive UAVs that are lost by the rules of the module docstring.

    last_rx: each UAV link's last frame (monotonic s, 0 = never heard: not judged);
    others_rx: the other links' (the GER gateway's, the airship's);
    peer_s: each UAV's silence in its peer's own time (`peer_seconds`), or None where it is not known.
    """
    heard = [t for t in (*last_rx, *others_rx) if t > 0]
    if not heard:
        return []
    freshest = max(heard)
    out = []
    for i, t in enumerate(last_rx):
        if not alive[i] or t <= 0:
            continue
        if peer_s is not None and peer_s[i] <= lost_after_s:
            continue  # the peer itself has not gone on that long: slow, not lost
        if freshest - t > lost_after_s and now - max(t, awake_since) > lost_after_s:
            out.append((i, now - t))
    return out


def all_silent(last_rx: Sequence[float], now: float, awake_since: float, dead_after_s: float) -> bool:
    """Every link that was ever heard has been silent `dead_after_s`, with this process awake that long."""
    heard = [t for t in last_rx if t > 0]
    return bool(heard) and now - max(max(heard), awake_since) > dead_after_s

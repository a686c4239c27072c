"""A bad radio, built into the SITL: datagram loss, duplication and reordering on a system's link.

`rescue-ctl sitl --link-loss P --link-dup P --link-reorder P --link-seed K` gives every
system's socket two `LinkFaults`, one per direction, each with its own random stream
(seeded by K, the system id and the direction), so that a run's faults are reproducible
and independent across links and directions. The controller's code path is untouched:
it meets the faults only as a peer would, on the wire.

Per datagram, in this order: lost with probability `loss`; else held back with
probability `reorder` until the next datagram of the same direction has gone (or
`HOLD_S` has passed), so that the two arrive swapped; and sent twice with probability
`dup`.
"""

from __future__ import annotations

import random
import threading
import time
from dataclasses import dataclass
from typing import Any, Optional

HOLD_S = 0.2  # wall: a held-back datagram goes out at the latest this long after it was due


@dataclass(frozen=True)
class LinkFaultSpec:
    """Probabilities per datagram and direction, and the seed of the faults' random streams."""

    loss: float = 0.0
    dup: float = 0.0
    reorder: float = 0.0
    seed: int = 0

    def __post_init__(self):
        for name in ("loss", "dup", "reorder"):
            v = getattr(self, name)
            if not 0.0 <= v < 1.0:
                raise ValueError(f"link {name} = {v}: must be in [0, 1)")

    @property
    def active(self) -> bool:
        return self.loss > 0 or self.dup > 0 or self.reorder > 0


class LinkFaults:
    """One direction of one link: `apply(item)` gives the items to deliver now, in order;
    `due()` gives a held-back item whose time is up."""

    def __init__(self, spec: LinkFaultSpec, sysid: int, direction: str):
        self.spec = spec
        self.rng = random.Random(f"{spec.seed}/{sysid}/{direction}")
        self._held: Optional[tuple[Any, float]] = None
        self.lost = self.duplicated = self.reordered = 0
        self._lock = threading.Lock()  # a system sends from its I/O thread and, for replies, from others

    def apply(self, item) -> list:
        with self._lock:
            return self._apply(item)

    def _apply(self, item) -> list:
        s, rng = self.spec, self.rng
        out: list = []
        if rng.random() < s.loss:
            self.lost += 1
        elif self._held is None and rng.random() < s.reorder:
            self._held = (item, time.monotonic())
            self.reordered += 1
        else:
            out.append(item)
            if rng.random() < s.dup:
                out.append(item)
                self.duplicated += 1
        if self._held is not None and out:  # the held one goes right after the one that overtook it
            out.append(self._held[0])
            self._held = None
        return out

    def due(self) -> list:
        with self._lock:
            if self._held is not None and time.monotonic() - self._held[1] > HOLD_S:
                item, self._held = self._held[0], None
                return [item]
            return []

    def stats(self) -> dict:
        return {"lost": self.lost, "duplicated": self.duplicated, "reordered": self.reordered}

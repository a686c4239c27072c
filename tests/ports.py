"""Free port blocks for tests that run real MAVLink systems (UDP) or Ray nodes (TCP) side by side."""

from __future__ import annotations

import socket


def free_port_block(above: int = 1, below: int = 0, host: str = "0.0.0.0", kind: int = socket.SOCK_DGRAM) -> int:
    """A base port P with P − below … P + above − 1 all free on `host` (MAVSDK binds 0.0.0.0),
    for sockets of `kind` (UDP by default, socket.SOCK_STREAM for TCP).

    The SITL's systems use P + i for UAV i and P − 10, P − 9 for the GER gateway and the airship.
    """
    for _ in range(200):
        probe = socket.socket(socket.AF_INET, kind)
        probe.bind((host, 0))
        base = probe.getsockname()[1]
        probe.close()
        if base - below < 1034 or base + above >= 65535:
            continue
        socks = []
        try:
            for k in range(-below, above):
                s = socket.socket(socket.AF_INET, kind)
                socks.append(s)
                s.bind((host, base + k))
            return base
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise RuntimeError("no free port block")

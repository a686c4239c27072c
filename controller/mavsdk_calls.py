"""The live controller's calls into MAVSDK: its log lines routed to the recording, retried calls with
one-line errors, and the private loopback ports MAVSDK listens on."""

from __future__ import annotations

import asyncio
import socket


class LiveError(RuntimeError):
    """The live run could not go on (a system never appeared, a slot timed out, every peer went silent)."""


def route_mavsdk_logs(recorder) -> None:
    """MAVSDK's own log lines go to the recording's /events (name "mavsdk"), not to the terminal."""
    from mavsdk.logging import LogLevel, log_subscribe

    levels = {LogLevel.WARN: "warning", LogLevel.ERROR: "error"}

    def handler(level, message, file, line) -> bool:
        recorder.log(levels.get(level, "info"), message, name="mavsdk")
        return True

    log_subscribe(handler)


async def retry(call, what: str, tries: int = 5):
    """Await a MAVSDK call up to `tries` times (10 s each): MAVSDK gives up on a transfer after its own few
    retries, which a lossy link exhausts now and then (every call used here may be repeated safely)."""
    last = None
    for _ in range(tries):
        try:
            return await asyncio.wait_for(call(), 10.0)
        except Exception as exc:  # MAVSDK raises its own error types per plugin
            last = exc
            await asyncio.sleep(0.2)
    raise LiveError(f"could not {what}: {reason(last)}")


def reason(exc: Exception) -> str:
    """A MAVSDK error's result and the call that failed, without its parameters (raw item reprs)."""
    result, origin = getattr(exc, "result", None), getattr(exc, "origin", None)
    if result is not None and origin is not None:
        return f"{getattr(result, 'name', result)} ({origin})"
    return str(exc) or type(exc).__name__


def free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port

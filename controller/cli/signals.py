"""SIGTERM and SIGHUP end a command as Ctrl-C does, so that a `kill`, `timeout`, systemd or a closed
terminal finishes the recording, stops the SITL and PX4, and exits 128 + the signal's number.

The handler hands the signal to whatever handles Ctrl-C at that moment: Python's KeyboardInterrupt,
or asyncio's runner, which cancels its task first so that the flight's clean-up runs. `received` holds the
signal that ended the command, for its exit code.
"""

from __future__ import annotations

import signal
import threading

received: list[int] = []
"""The SIGTERM or SIGHUP that asked this process to end, if any."""


def _as_interrupt(signum: int, frame) -> None:
    if not received:
        received.append(signum)
    handler = signal.getsignal(signal.SIGINT)
    if callable(handler):  # Python's KeyboardInterrupt, or asyncio's runner cancelling its main task
        handler(signal.SIGINT, frame)
    else:  # SIGINT made ignored since `install`: Ctrl-C's exception all the same
        raise KeyboardInterrupt


def install() -> dict:
    """Handle SIGTERM and SIGHUP as Ctrl-C until `restore`; returns the handlers they replace. Outside
    the main thread (signals cannot be handled there) nothing changes.

    A SIGINT that was ignored (a shell without job control starts background jobs so) is handled
    as Ctrl-C too: asyncio's runner then installs its own handler, which ends a flight by
    cancelling it, and `kill -INT` ends a background run as it ends a foreground one."""
    if threading.current_thread() is not threading.main_thread():
        return {}
    received.clear()
    previous = {sig: signal.signal(sig, _as_interrupt) for sig in (signal.SIGTERM, signal.SIGHUP)}
    if signal.getsignal(signal.SIGINT) == signal.SIG_IGN:
        previous[signal.SIGINT] = signal.signal(signal.SIGINT, signal.default_int_handler)
    return previous


def restore(previous: dict) -> None:
    for sig, handler in previous.items():
        signal.signal(sig, handler)


def exit_code(default: int = 130) -> int:
    """128 + the signal that ended the command, or `default` (Ctrl-C's 130)."""
    return 128 + received[0] if received else default


def name() -> str:
    """The ending signal's name ("SIGTERM"), or "Ctrl-C"."""
    return signal.Signals(received[0]).name if received else "Ctrl-C"

"""The command protocol: COMMAND_LONG and COMMAND_INT, each answered by exactly one COMMAND_ACK.

The ack goes to the sender (its system, component and UDP address); a command no
service registered is UNSUPPORTED, one whose handler raises is FAILED. Handlers run
under the system's lock and may append (message, to_sender) pairs to send after the ack.

Only commands for this component are answered (`MavNode` drops the others before they get
here): target_system its own or 0, target_component its own or 0 (broadcast). Several
components of one system may hear one broadcast (a client that sends to every address it
heard from), so a broadcast is answered only by a component that handles that command (for
REQUEST_MESSAGE and SET_MESSAGE_INTERVAL: a message it provides, `mine`), except by the
system's autopilot (`answers_every_broadcast`), which answers every one as PX4's does:
UNSUPPORTED for a command it does not know.

A parameter of ±inf is never a value, and NaN is one only where MAVLink lets it mean "not
given": a command with an infinite parameter, or NaN in one its handler `needs`, is DENIED
before the handler runs (a handler that still raises on a value is DENIED too, counted once
in the node's faults with no traceback).
"""

from __future__ import annotations

import math
from typing import Callable, Optional

from mavlink_bridge.dialect import rescue as mavlink

POSITION_COMMANDS = {  # COMMAND_INT x/y are lat/lon*1e7 for these
    mavlink.MAV_CMD_DO_REPOSITION,
    mavlink.MAV_CMD_NAV_TAKEOFF,
    mavlink.MAV_CMD_NAV_LAND,
    mavlink.MAV_CMD_DO_SET_HOME,
}

Handler = Callable[[tuple, int, list], int]
"""handler(params p1..p7, frame, reply) -> MAV_RESULT; p5/p6 are degrees for POSITION_COMMANDS."""


class CommandServer:
    """COMMAND_LONG / COMMAND_INT for one `MavNode`; `register(command, handler)` per command."""

    def __init__(self, node, *, answers_every_broadcast: bool = False):
        self.node = node
        self.answers_every_broadcast = answers_every_broadcast
        """The system's autopilot: a broadcast command it does not handle is UNSUPPORTED, not ignored."""
        self.handlers: dict[int, Handler] = {}
        self.needs: dict[int, tuple] = {}  # command -> indices of the parameters that must be finite
        self.mine: dict[int, Callable[[tuple], bool]] = {}  # command -> whether a broadcast of it is ours
        self.received = 0
        """Commands answered: those for this component (see the module docstring)."""
        self.acks_sent = 0
        node.on("COMMAND_LONG", self._h_command_long)
        node.on("COMMAND_INT", self._h_command_int)

    def register(
        self, command: int, handler: Handler, needs: tuple = (), mine: Optional[Callable[[tuple], bool]] = None
    ) -> None:
        """Answer `command` with `handler`; `needs`: the parameter indices (0-based) it needs finite;
        `mine(params)`: whether a broadcast of it concerns this component (None: always)."""
        self.handlers[command] = handler
        self.needs[command] = tuple(needs)
        if mine is not None:
            self.mine[command] = mine

    def answers(self, command: int, p: tuple, target_component: int) -> bool:
        """Whether this component answers `command` with parameters `p` sent to `target_component`
        (its own id or 0: `MavNode` drops the rest)."""
        if target_component != 0 or self.answers_every_broadcast:
            return True
        if command not in self.handlers:
            return False
        mine = self.mine.get(command)
        try:
            return mine is None or bool(mine(p))
        except (ValueError, OverflowError, TypeError):
            return False

    def _h_command_long(self, msg, addr) -> None:
        self._run(
            msg,
            addr,
            msg.command,
            (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7),
            mavlink.MAV_FRAME_GLOBAL,
        )

    def _h_command_int(self, msg, addr) -> None:
        if msg.command in POSITION_COMMANDS:
            p5 = msg.x * 1e-7 if msg.x != 0 else float("nan")
            p6 = msg.y * 1e-7 if msg.y != 0 else float("nan")
        else:
            p5, p6 = float(msg.x), float(msg.y)
        self._run(msg, addr, msg.command, (msg.param1, msg.param2, msg.param3, msg.param4, p5, p6, msg.z), msg.frame)

    def _run(self, msg, addr, command: int, p: tuple, frame: int) -> None:
        node = self.node
        if not self.answers(command, p, msg.target_component):
            return  # a broadcast for another component of this system
        self.received += 1
        reply: list = []
        handler = self.handlers.get(command)
        if handler is None:
            result = mavlink.MAV_RESULT_UNSUPPORTED
        elif any(math.isinf(v) for v in p) or any(math.isnan(p[i]) for i in self.needs.get(command, ())):
            result = mavlink.MAV_RESULT_DENIED
        else:
            try:
                with node.lock:
                    result = handler(p, frame, reply)
            except (ValueError, OverflowError) as exc:  # a value the handler cannot use
                node.fault(f"command {command}", exc)
                result = mavlink.MAV_RESULT_DENIED
                reply = []
            except Exception as exc:
                node.fault(f"command {command}", exc)
                result = mavlink.MAV_RESULT_FAILED
                reply = []
        node.send(node.mav.command_ack_encode(command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()), addr)
        self.acks_sent += 1
        for m, to_sender in reply:
            node.send(m, addr if to_sender else None)

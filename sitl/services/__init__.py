"""MAVLink microservices shared by every simulated system (UAV autopilot, GER gateway, airship).

`link.MavNode` is the system's UDP link and dispatch; `telemetry`, `command`,
`mission` and `params` are services a system composes on it.
"""

from .command import CommandServer
from .link import MavNode
from .mission import Item, MissionServer
from .params import ParamServer
from .telemetry import StreamServer

__all__ = ["CommandServer", "Item", "MavNode", "MissionServer", "ParamServer", "StreamServer"]

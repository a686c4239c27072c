"""Layer 2, the live run: the controller against real MAVLink systems (SITL, PX4, ArduPilot) over UDP.

`controller` (`LiveController`: the slot's decision, legs as missions, offload commands, results),
`slots` (a slot as data: `SlotPlan`, `SlotRecord`, `LiveSummary`), `phases` (discovery, take-off,
landing), `watch` (lost and re-admitted UAVs, the dead-peer rules),
`telemetry` (MAVLink → the `WorldView` the decision reads), `liveness` (which links are lost),
`mavsdk_calls` (retried MAVSDK calls, `LiveError`), `autopilots` (what differs between PX4 and
ArduPilot, one class per family), `mav_protocol` (the command and mission protocols by pymavlink),
`px4` (PX4 or ArduCopter SITL instances as autopilots) and
`runner` (`rescue-ctl run`: the SITL child, the controller, the recording). It may import the
decision and policy layers, never learning or the experiments: it plans legs without running the
slot model, except for `runner`'s comparison run of the same episode.
"""

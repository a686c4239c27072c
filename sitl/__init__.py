"""The SITL: simulated PX4 UAVs, the GER gateway and the airship as MAVLink 2 systems over UDP, on one clock.

`fleet.Fleet` runs them; `services` holds the MAVLink microservices they share.
"""

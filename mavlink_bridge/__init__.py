"""The rescue MAVLink dialect, links, mission helpers and the MCAP recorder (issue 4/5; empty so far)."""

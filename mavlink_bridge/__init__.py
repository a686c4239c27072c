"""MAVLink for the controller and the SITL: the `rescue` dialect, the id/port contract, signing, the recording relay, the MCAP recorder and replay."""

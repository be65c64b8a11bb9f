"""MAVLink for rover-iba: the ardupilotmega dialect, sans-IO framing and pure conversions.

Nothing in this package touches a socket, a serial port or the clock. The companion service and
the bundled SITL (``sitl/``) both use it, so what one encodes the other decodes with the same
code. Facts about ArduPilot Rover are from ``shared/reference/ardupilot-rover-mavlink.md``.
"""

"""rover-iba: Bug-family obstacle avoidance for ArduPilot ground rovers.

The internal frame everywhere is local NED: x north, y east (metres from the EKF origin or
the world's home), yaw clockwise from north in radians wrapped to (-pi, pi]. Conversions to
other frames happen only at the edges (MAVLink, plots).
"""

__version__ = "0.1.0"

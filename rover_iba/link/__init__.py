"""The MAVLink link to the autopilot: connection strings, asyncio transports and the vehicle.

Only this package touches sockets and serial ports; everything it decodes goes through the
pure conversions in :mod:`rover_iba.mavlink`.
"""

"""The bundled rover SITL: a simulated ArduPilot Rover flight controller over MAVLink 2.

It reuses rover-iba's world model, kinematics, ray caster and MAVLink codec (``rover_iba``
never imports ``sitl``). Run it with ``rover-iba-sitl``; see docs/sitl.md.
"""

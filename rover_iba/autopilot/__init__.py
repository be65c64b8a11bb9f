"""The autopilots rover-iba drives: one interface (:class:`Autopilot`), two implementations.

``--autopilot auto`` (the default, ``[link] autopilot``) recognises the autopilot from its
HEARTBEAT: ``MAV_AUTOPILOT_PX4`` (12) is PX4, anything else is driven as ArduPilot Rover (as
before PX4 support: ArduPilot sends 3). Naming one (``px4`` or ``ardupilot``) is for a link whose
HEARTBEAT does not say (``MAV_AUTOPILOT_GENERIC``, a bridge); a HEARTBEAT that names the other
one is refused.
"""

from __future__ import annotations

from rover_iba.autopilot.ardupilot import ArduPilotRover
from rover_iba.autopilot.base import Autopilot, ModeRequest, VehicleStatus
from rover_iba.autopilot.px4 import Px4Rover
from rover_iba.mavlink.dialect import mavlink

AUTOPILOT_NAMES = ("auto", "ardupilot", "px4")
_KNOWN = {mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA: "ardupilot", mavlink.MAV_AUTOPILOT_PX4: "px4"}


def make_autopilot(name: str) -> Autopilot:
    """A fresh implementation by name ("ardupilot" or "px4")."""
    if name == "px4":
        return Px4Rover()
    if name == "ardupilot":
        return ArduPilotRover()
    raise ValueError(f"unknown autopilot {name!r}: expected ardupilot or px4")


def autopilot_for(heartbeat_autopilot: int, named: str = "auto") -> Autopilot | str:
    """The implementation for an autopilot whose HEARTBEAT says ``heartbeat_autopilot``, given
    what the user named; a string says why they disagree."""
    said = _KNOWN.get(int(heartbeat_autopilot))
    if named == "auto":
        return make_autopilot(said or "ardupilot")
    if said is not None and said != named:
        return (f"--autopilot {named}, but the HEARTBEAT says MAV_AUTOPILOT {int(heartbeat_autopilot)} ({said}); "
                "name the right one or use --autopilot auto")
    return make_autopilot(named)


__all__ = ["AUTOPILOT_NAMES", "ArduPilotRover", "Autopilot", "ModeRequest", "Px4Rover", "VehicleStatus",
           "autopilot_for", "make_autopilot"]

"""The pilot gate: the rover out of the autopilot's drive mode (ArduPilot's GUIDED, PX4's
OFFBOARD), or disarmed, means a person, a mission or the autopilot's own failsafe has it. The
service stops commanding at once and never switches back (exit 5). What counts as the drive mode
is the autopilot's (``rover_iba.autopilot``)."""

from __future__ import annotations

from rover_iba.autopilot import ArduPilotRover, Autopilot
from rover_iba.gates.tick import PASS, End, Observer, Tick, Verdict

PILOT_OVERRIDE = 5   # Outcome.PILOT_OVERRIDE


class PilotGate(Observer):
    name = "pilot"

    def __init__(self, autopilot: Autopilot | None = None) -> None:
        self.autopilot = autopilot if autopilot is not None else ArduPilotRover()

    def check(self, tick: Tick) -> Verdict:
        why = self.autopilot.override(tick.mode, tick.armed)
        if why is None:
            return PASS
        return End(PILOT_OVERRIDE, f"pilot took control ({why}); stopped commanding")

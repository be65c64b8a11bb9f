"""The pilot gate: a mode other than GUIDED, or a disarmed rover, means a person (or a mission)
has the rover. The service stops commanding at once and never switches back (exit 5)."""

from __future__ import annotations

from rover_iba.gates.tick import PASS, End, Observer, Tick, Verdict
from rover_iba.mavlink.dialect import RoverMode

PILOT_OVERRIDE = 5   # Outcome.PILOT_OVERRIDE


def mode_name(mode: int | None) -> str:
    try:
        return RoverMode(mode).name if mode is not None else "unknown"
    except ValueError:
        return str(mode)


class PilotGate(Observer):
    name = "pilot"

    def __init__(self, guided_mode: int = RoverMode.GUIDED) -> None:
        self.guided_mode = guided_mode

    def check(self, tick: Tick) -> Verdict:
        if tick.mode == self.guided_mode and tick.armed:
            return PASS
        why = "disarmed" if tick.mode == self.guided_mode else f"mode {mode_name(tick.mode)}"
        return End(PILOT_OVERRIDE, f"pilot took control ({why}); stopped commanding")

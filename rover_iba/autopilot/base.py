"""What differs between the autopilots rover-iba drives, behind one small interface.

The control tick, the gates and the planners never ask which autopilot they drive. Everything
that depends on it lives in one :class:`Autopilot`: the mode the service drives in and the one it
leaves the rover in, how modes are numbered, named and asked for, when the vehicle counts as
ready, which streams to ask for, the setpoint message, the autopilot's own timeout for a setpoint
(the setpoint-lifetime rule, docs/reliability.md) and what "the pilot took the rover" looks like.
Two implementations: :class:`rover_iba.autopilot.ardupilot.ArduPilotRover` (GUIDED) and
:class:`rover_iba.autopilot.px4.Px4Rover` (OFFBOARD).

Everything here is pure: numbers in, numbers or messages out. The link (``rover_iba/link/``)
reads the vehicle's state into a :class:`VehicleStatus` and sends what the autopilot builds.
"""

from __future__ import annotations

import abc
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING

from rover_iba.mavlink.dialect import MAVMessage
from rover_iba.types import VelocityCommand

if TYPE_CHECKING:
    from rover_iba.config import VehicleLimits


@dataclass(frozen=True)
class VehicleStatus:
    """The latest of what an autopilot reports about itself (None: not heard yet)."""

    mode: int | None = None              # HEARTBEAT custom_mode
    armed: bool = False
    system_status: int | None = None     # HEARTBEAT system_status (MAV_STATE)
    ekf_flags: int | None = None         # EKF_STATUS_REPORT.flags (ArduPilot)
    estimator_flags: int | None = None   # ESTIMATOR_STATUS.flags (PX4)
    sensors_health: int | None = None    # SYS_STATUS.onboard_control_sensors_health


@dataclass(frozen=True)
class ModeRequest:
    """MAV_CMD_DO_SET_MODE's first three parameters: base mode, then the custom mode as the
    autopilot wants it (ArduPilot: the mode number; PX4: main mode and sub mode)."""

    base_mode: float
    custom_mode: float
    custom_sub_mode: float = 0.0

    def params(self) -> tuple[float, float, float]:
        return self.base_mode, self.custom_mode, self.custom_sub_mode


class Autopilot(abc.ABC):
    """One autopilot's side of the contract (see the module docstring)."""

    name: str               # "ardupilot" | "px4": what --autopilot takes
    label: str              # for people: "ArduPilot Rover", "PX4"
    mav_autopilot: int      # HEARTBEAT.autopilot (MAV_AUTOPILOT) it sends
    drive_mode: int         # custom_mode of the mode the service drives in
    hold_mode: int          # custom_mode it leaves the rover in at the end
    parked_modes: frozenset[int]   # modes a served goal may start from and a hold may switch away from
    heartbeat_interval_us: int | None   # HEARTBEAT asked at this interval; None: the autopilot refuses
    stream_fallback: bool   # REQUEST_DATA_STREAM when a SET_MESSAGE_INTERVAL is refused
    prestream_s: float      # stop setpoints streamed this long before the drive mode is asked for
    ready_wait: str         # what the service waits for before it drives, for the log
    vehicle_params: tuple[str, ...]   # parameters read from the vehicle at start (setpoint lifetime, encoding)

    # --- modes ----------------------------------------------------------------------------------

    @abc.abstractmethod
    def mode_name(self, mode: int | None) -> str:
        """A mode's name as the autopilot's ground stations show it ("unknown" for None)."""

    @abc.abstractmethod
    def mode_request(self, mode: int) -> ModeRequest:
        """How to ask for ``mode`` with MAV_CMD_DO_SET_MODE."""

    @abc.abstractmethod
    def initialising(self, status: VehicleStatus) -> bool:
        """True while the autopilot is still booting and answers no commands."""

    def override(self, mode: int | None, armed: bool) -> str | None:
        """None while the rover is the service's (drive mode, armed); otherwise why not, for the
        pilot gate's message: someone (a pilot, a mission, the autopilot's failsafe) has it."""
        if mode == self.drive_mode and armed:
            return None
        return "disarmed" if mode == self.drive_mode else f"mode {self.mode_name(mode)}"

    # --- readiness and streams ------------------------------------------------------------------

    @abc.abstractmethod
    def ready(self, status: VehicleStatus) -> bool:
        """The estimator has an absolute horizontal position: the service may drive."""

    @abc.abstractmethod
    def stream_rates(self, rate_hz: float) -> dict[int, float]:
        """Message id -> rate the service asks for with SET_MESSAGE_INTERVAL."""

    # --- setpoints ------------------------------------------------------------------------------

    @abc.abstractmethod
    def setpoint(self, command: VelocityCommand, time_boot_ms: int, target_system: int,
                 target_component: int) -> MAVMessage:
        """The message that makes the autopilot run ``command`` (a stop when it cannot)."""

    def runnable(self, command: VelocityCommand) -> VelocityCommand:
        """What the autopilot will actually do with ``command`` (the same, unless it cannot)."""
        return command

    def drivable(self, vehicle: VehicleLimits) -> VehicleLimits:
        """The vehicle as this autopilot lets the service drive it: the planner is made for these
        limits, so it never plans a move the setpoint cannot carry (the same, unless it cannot)."""
        return vehicle

    def wire(self, vehicle: VehicleLimits, command: VelocityCommand) -> VelocityCommand:
        """The command as it must be written for this autopilot to make the planner's path (the
        same unless its controller needs a correction, e.g. ArduPilot's car steering)."""
        return command

    @abc.abstractmethod
    def setpoint_lifetime_s(self, params: Mapping[str, float]) -> float:
        """How long the autopilot runs the last setpoint before it stops the rover by itself,
        from the values of :attr:`vehicle_params` read from the vehicle."""

    def configure(self, params: Mapping[str, float]) -> list[str]:
        """Take the parameters read from the vehicle; warnings for the operator, if any."""
        return []

    def decode_param(self, value: float, param_type: int) -> float:
        """A PARAM_VALUE's value as a number (autopilots encode integers differently)."""
        return value

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {self.name}>"

"""Value types shared by planners, simulator and service.

All are frozen dataclasses with units in their field names. Frame: local NED (x north,
y east, metres; yaw clockwise from north, radians in (-pi, pi]). Bearings of range readings
are relative to the vehicle's heading, clockwise positive (right), as in MAVLink's body FRD.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


def wrap_angle(angle_rad: float) -> float:
    """Wrap an angle to (-pi, pi]."""
    wrapped = math.remainder(angle_rad, math.tau)
    return math.pi if wrapped == -math.pi else wrapped


@dataclass(frozen=True, slots=True)
class Point2D:
    x_m: float
    y_m: float

    def distance_to(self, other: Point2D) -> float:
        return math.hypot(other.x_m - self.x_m, other.y_m - self.y_m)

    def bearing_to(self, other: Point2D) -> float:
        """World heading (rad) from this point toward ``other``."""
        return math.atan2(other.y_m - self.y_m, other.x_m - self.x_m)


@dataclass(frozen=True, slots=True)
class Pose2D:
    x_m: float
    y_m: float
    yaw_rad: float

    @property
    def point(self) -> Point2D:
        return Point2D(self.x_m, self.y_m)


def _frozen_array(values: FloatArray | list[float] | tuple[float, ...]) -> FloatArray:
    array = np.array(values, dtype=np.float64)
    array.setflags(write=False)
    return array


@dataclass(frozen=True, eq=False)
class RangeScan:
    """The latest range readings, one entry per beam or sector.

    ``range_m`` is finite for a return, ``inf`` for "nothing within max_range_m" and ``nan``
    for "no valid reading" (dropped, stale or never received): planners must treat ``nan`` as
    unknown, never as free.
    """

    bearing_rad: FloatArray
    fov_rad: FloatArray
    range_m: FloatArray
    min_range_m: FloatArray
    max_range_m: FloatArray

    @classmethod
    def from_sequences(
        cls,
        bearing_rad: FloatArray | list[float] | tuple[float, ...],
        fov_rad: FloatArray | list[float] | tuple[float, ...],
        range_m: FloatArray | list[float] | tuple[float, ...],
        min_range_m: FloatArray | list[float] | tuple[float, ...],
        max_range_m: FloatArray | list[float] | tuple[float, ...],
    ) -> RangeScan:
        scan = cls(
            _frozen_array(bearing_rad),
            _frozen_array(fov_rad),
            _frozen_array(range_m),
            _frozen_array(min_range_m),
            _frozen_array(max_range_m),
        )
        sizes = {a.shape for a in (scan.bearing_rad, scan.fov_rad, scan.range_m,
                                   scan.min_range_m, scan.max_range_m)}
        if len(sizes) != 1 or scan.bearing_rad.ndim != 1:
            raise ValueError("RangeScan arrays must be one-dimensional and of equal length")
        return scan

    def __len__(self) -> int:
        return int(self.bearing_rad.shape[0])


@dataclass(frozen=True)
class Observation:
    """Everything a planner may know at one instant."""

    t_s: float
    pose: Pose2D
    scan: RangeScan


class PlanStatus(enum.Enum):
    RUNNING = "running"
    REACHED = "reached"
    UNREACHABLE = "unreachable"


@dataclass(frozen=True)
class VelocityCommand:
    """A unicycle command: forward speed and turn rate (clockwise positive, like NED yaw).

    ``mode`` is the planner's current behaviour (for logs, trajectories and STATUSTEXT);
    ``status`` says whether the run goes on; ``squeezing``: the follower is passing a gap too
    narrow for its preferred margin, at the minimum one (the service logs where it starts and ends).
    """

    speed_mps: float
    yaw_rate_radps: float
    status: PlanStatus = PlanStatus.RUNNING
    mode: str = ""
    note: str = field(default="", compare=False)
    squeezing: bool = field(default=False, compare=False)

    @classmethod
    def stop(cls, status: PlanStatus, mode: str, note: str = "") -> VelocityCommand:
        return cls(0.0, 0.0, status, mode, note)

"""What one control tick knows, and what a gate may answer.

The control loop (``rover_iba.service.Service.drive_to``) takes a :class:`Tick` of the vehicle's
state once per period, passes it through an ordered list of gates (``rover_iba.gates``) and only
then asks the planner. A gate answers :class:`Pass` (go on, perhaps with a cleaner scan or a
request to plan afresh), :class:`Stop` (zero velocity this tick, for a reason that becomes the
STATUSTEXT / MQTT event) or :class:`End` (the goal is over: an outcome for the process, or None
when the orders withdrew it). Gates say things through an :class:`Announcer`, once per episode.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

from rover_iba.range_picture import RangeSnapshot
from rover_iba.types import Point2D, Pose2D, RangeScan


@dataclass(frozen=True)
class Tick:
    """The inputs of one tick, read once from the vehicle (times in the service clock's seconds)."""

    now_s: float
    late_s: float                 # since the previous tick
    link_age_s: float             # since the last message from the autopilot
    link_closed: bool
    mode: int | None
    armed: bool
    pose: Pose2D | None
    pose_age_s: float             # the older of position and attitude
    pose_t_s: float               # arrival of the latest LOCAL_POSITION_NED
    pose_boot_ms: int | None      # the autopilot's stamp on it
    latest_boot_ms: int           # the newest autopilot stamp seen
    ranges: RangeSnapshot | None
    commanded_mps: float = 0.0    # the forward speed last sent


@dataclass(frozen=True)
class NewGoal:
    point: Point2D
    goal_id: str | None
    version: int


@dataclass(frozen=True)
class Pass:
    """Go on. ``scan``: plan with this instead of the tick's; ``replan``: the planner starts
    afresh from here; ``goal``: and toward this goal."""

    scan: RangeScan | None = None
    replan: bool = False
    goal: NewGoal | None = None


@dataclass(frozen=True)
class Stop:
    """Zero velocity this tick. ``reason`` is short and stable (counted, shown as "stopped: why");
    ``replan``/``forget``: plan afresh when driving resumes, forgetting what was seen (the pose
    itself changed)."""

    reason: str
    replan: bool = False
    forget: bool = False


@dataclass(frozen=True)
class End:
    """The goal is over: ``outcome`` is the process's (None: the orders withdrew it)."""

    outcome: int | None
    message: str


Verdict = Pass | Stop | End
PASS = Pass()


class Announcer(Protocol):
    """How gates speak: the log and STATUSTEXT (``say``), the MQTT event topic (``notify``)."""

    def say(self, text: str, severity: int, once: str | None = None) -> None: ...

    def forget(self, once: str) -> None:
        """``once`` may be said again (its episode is over)."""

    def said(self, once: str) -> bool: ...

    def notify(self, event: str, **fields: Any) -> None: ...


class Gate(Protocol):
    """One safety rule. ``observe`` sees every tick (to keep its own state honest); ``check``
    only the ticks every earlier gate passed."""

    name: str

    def observe(self, tick: Tick) -> None: ...

    def check(self, tick: Tick) -> Verdict: ...


class Observer:
    """Mix-in: a gate that needs to see nothing but the ticks it checks."""

    def observe(self, tick: Tick) -> None:
        return None

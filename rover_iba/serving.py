"""``rover-iba --serve``: hold the link and drive to goals that arrive from outside.

The MQTT bridge (``rover_iba.mqtt.bridge``) offers goals and commands here; each is accepted or
refused at once with a reason (docs/mqtt.md), and an accepted one lands in the service's
:class:`~rover_iba.orders.Orders`, which the one control loop (``Service.drive_to``) reads every
tick. Nothing here talks to the broker: the bridge is an observer (``Service.listeners``) and a
reader of :meth:`Serving.snapshot`.

Policy: a goal switches the rover to the autopilot's drive mode (GUIDED, or PX4's OFFBOARD; it
arms it only with ``--arm``), like a goal given on the command line. A pilot's mode change, a
lost link or a refused mode ends the goal: it is reported (``pilot_override`` / ``failsafe``)
and dropped, never resumed on its own; the next goal is the operator's call. Reached or
unreachable: zero velocity and HOLD (PX4: AUTO.LOITER), then wait for the next.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
from collections.abc import Awaitable
from typing import Any

from rover_iba.errors import CommandRejectedError, ConfigError, LinkError
from rover_iba.mavlink.dialect import mavlink
from rover_iba.mavlink.geodesy import latlon_from_ned, ned_from_latlon
from rover_iba.orders import Geofence, Goal
from rover_iba.planners import make_planner
from rover_iba.service import STOP, GoalSpec, Outcome, RunEnded, Service
from rover_iba.types import Point2D

log = logging.getLogger("rover_iba.serving")
M = mavlink


# Modes a goal may start from, and a hold may switch away from (the autopilot's parked_modes:
# HOLD or GUIDED; PX4's AUTO.LOITER or OFFBOARD): the rover is parked or already ours. Any other
# mode means a pilot (or a mission) has the rover, and MQTT never overrides that.


class Serving:
    def __init__(self, service: Service) -> None:
        self.svc = service
        self.ready = False  # start-up done: goals may be offered
        m = service.config.mqtt
        # centred once home is known at start-up; ArduPilot moves home on arming, the fence stays
        self.geofence = Geofence(m.geofence_radius_m, polygon=m.geofence_polygon)

    def offer_goal(self, goal_id: str, spec: GoalSpec) -> str | None:
        """Take a goal (local NED or lat/lon) from outside: None when accepted, else the reason.
        An accepted goal replaces the current one at the next control tick."""
        reason = self._goal_refusal(goal_id, spec)
        if reason is not None:
            self.svc.stats.goals_refused += 1
            log.warning("goal %s refused: %s", goal_id, reason)
            return reason
        return None

    def _goal_refusal(self, goal_id: str, spec: GoalSpec) -> str | None:
        if not self.ready:
            return "not ready: the vehicle is still starting up"
        if not self.svc.link_ok():
            return "link to the autopilot lost"
        v = self.svc.vehicle
        if not self._parked(v.mode):
            ap = self.svc.autopilot
            return (f"mode {ap.mode_name(v.mode)}: a pilot has the rover; switch it to {ap.mode_name(ap.hold_mode)} "
                    f"(or {ap.mode_name(ap.drive_mode)}) to take goals")
        if spec.north_m is not None and spec.east_m is not None:
            point = Point2D(spec.north_m, spec.east_m)
        elif spec.lat_deg is not None and spec.lon_deg is not None:
            if self.svc.vehicle.origin is None:
                return "no EKF origin yet: send local x_m, y_m"
            point = Point2D(*ned_from_latlon(*self.svc.vehicle.origin, spec.lat_deg, spec.lon_deg))
        else:
            return "expected x_m and y_m, or lat_deg and lon_deg"
        reason = self.geofence.refuses(point.x_m, point.y_m)
        if reason is not None:
            return reason
        current = self.svc.orders.goal
        if current is not None and current.id == goal_id and current.point == point:
            return None  # a repeat (MQTT QoS 1 may deliver twice): nothing changes
        self.svc.orders.set_goal(Goal(goal_id, point))
        self.svc.stats.goals_accepted += 1
        log.info("goal %s accepted: N%.1f E%.1f", goal_id, point.x_m, point.y_m)
        self.svc.notify("goal_accepted", goal_id=goal_id, x_m=point.x_m, y_m=point.y_m)
        return None

    def offer_command(self, command: str) -> str | None:
        """``stop``, ``resume`` or ``hold`` from outside: None when accepted, else the reason."""
        if not self.ready:
            return "not ready: the vehicle is still starting up"
        mode = self.svc.vehicle.mode
        if command == "hold" and self.svc.orders.goal is None and not self._parked(mode):
            return (f"mode {self.svc.mode_name(mode)}: a pilot has the rover; not switching it to "
                    f"{self.svc.mode_name(self.svc.autopilot.hold_mode)}")
        # hold while the link is lost is kept: the goal is dropped now, HOLD sent when it returns
        reason = self.svc.orders.command(command)
        log.info("command %s %s", command, "accepted" if reason is None else f"refused: {reason}")
        return reason

    def _parked(self, mode: int | None) -> bool:
        ap = self.svc.vehicle.autopilot
        return ap is not None and mode in ap.parked_modes

    def _home_ned(self) -> Point2D:
        """Home in local NED (the geofence's centre); the EKF origin when home is not known."""
        v = self.svc.vehicle
        if v.home is None or v.origin is None:
            return Point2D(0.0, 0.0)
        return Point2D(*ned_from_latlon(*v.origin, *v.home))

    def snapshot(self) -> dict[str, Any]:
        """The state the bridge publishes: one flat dict (docs/mqtt.md, ``state``)."""
        v, now = self.svc.vehicle, self.svc.clock.now()
        pose, _ = v.pose(now)
        lat = lon = None
        if pose is not None and v.origin is not None:
            lat, lon = latlon_from_ned(*v.origin, pose.x_m, pose.y_m)
        goal = self.svc.orders.goal
        return {
            "t_s": round(now, 3),
            "x_m": None if pose is None else round(pose.x_m, 3),
            "y_m": None if pose is None else round(pose.y_m, 3),
            "lat_deg": lat, "lon_deg": lon,
            "heading_deg": None if pose is None else round(math.degrees(pose.yaw_rad) % 360.0, 2),
            "speed_mps": v.ground_speed_mps(),
            "mode": self.svc.mode_name(v.mode), "armed": v.armed,
            "planner": self.svc.planner_name, "planner_mode": self.svc.planner_mode,
            "goal": None if goal is None else {"id": goal.id, "x_m": goal.point.x_m, "y_m": goal.point.y_m},
            "paused": self.svc.orders.paused,
            "stopped": self.svc.stop_reason or None,
            "nearest_obstacle_m": self.svc.nearest_obstacle_m(),
            "link_ok": self.svc.link_ok(),
            "ready": self.ready,
        }

    async def serve(self) -> Outcome:
        """Hold the link and drive to the goals that arrive in ``self.svc.orders`` until interrupted
        or the transport closes. A lost or refused goal is reported and dropped, never retried:
        the service waits for the next. Without a goal it sends nothing that moves the rover."""
        start = self.svc.clock.now()
        outcome = Outcome.INTERRUPTED
        try:
            make_planner(self.svc.planner_name, self.svc.config.vehicle, self.svc.config.planner)
            await self.svc.unless_stopped(self.svc.prepare())
            await self.svc.unless_stopped(self._learn_origin_and_home())
            centre = self._home_ned()
            self.geofence = Geofence(self.geofence.radius_m, centre.x_m, centre.y_m, self.geofence.polygon)
            self.ready = True
            self.svc.event("serving: waiting for goals")
            while not self.svc.stop.is_set():
                if self.svc.vehicle.closed:
                    raise RunEnded(Outcome.LINK_LOST, "the link to the autopilot closed")
                if self.svc.orders.hold_requested and self.svc.link_ok():
                    await self._hold()
                elif self.svc.orders.goal is not None and self.svc.link_ok():
                    await self._serve_goal(self.svc.orders.goal)
                else:
                    await self.svc.clock.sleep(0.05)
            self.svc.stats.message = "interrupted"
        except RunEnded as end:
            outcome, self.svc.stats.message = end.outcome, end.message
        except ConfigError as exc:
            outcome, self.svc.stats.message = Outcome.USAGE, str(exc)
        except Exception as exc:  # as in run(): a bug ends in a stop and one line
            log.exception("unexpected error")
            outcome, self.svc.stats.message = Outcome.NOT_READY, f"unexpected error: {exc!r}"
        finally:
            self.ready = False
            await self.svc.finish(outcome)
        self.svc.stats.outcome = outcome.name.lower()
        self.svc.stats.time_s = self.svc.clock.now() - start
        self.svc.stats.collect_drops(self.svc.vehicle)
        return outcome

    async def _learn_origin_and_home(self) -> None:
        """The EKF origin (for lat/lon goals and state) and home (the geofence's centre)."""
        v = self.svc.vehicle
        for _ in range(3):
            if v.origin is None:
                await v.request_message(M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN)
            if v.home is None:
                await v.request_message(M.MAVLINK_MSG_ID_HOME_POSITION)
            await self.svc.clock.sleep(0.3)
            if v.origin is not None and v.home is not None:
                return
        if v.origin is None:
            log.warning("no GPS_GLOBAL_ORIGIN: lat/lon goals will be refused until it arrives")
        if v.home is None:
            log.warning("no HOME_POSITION: the geofence is centred on the EKF origin")

    async def _serve_goal(self, goal: Goal) -> None:
        """One goal from the orders, to its end. Raises RunEnded only for a signal or a closed link."""
        version = self.svc.orders.version
        self.svc.goal_id, self.svc.goal_point = goal.id, goal.point
        t_drive = self.svc.clock.now()
        try:
            self.svc.vehicle.drain()                     # the mode as it is now, not a turn or two ago
            if self.svc.vehicle.closed:
                raise RunEnded(Outcome.LINK_LOST, "link closed before the goal started")
            if not self._parked(self.svc.vehicle.mode):  # the pilot took it between accept and engage
                raise RunEnded(Outcome.PILOT_OVERRIDE, f"pilot took control (mode "
                               f"{self.svc.mode_name(self.svc.vehicle.mode)}) before the goal started")
            if not await self._unless_superseded(self.svc.engage(confirm=True), version):
                return                               # a new goal or hold came in while engaging
            # with the goal's own version: a change during the last moments of engaging is seen
            # at the first tick, before any setpoint
            result = await self.svc.drive_to(goal.point, goal.id, version)
        except RunEnded as end:
            if end.outcome is Outcome.INTERRUPTED or self.svc.vehicle.closed:
                raise
            if end.outcome is Outcome.PILOT_OVERRIDE:
                self.svc.event(end.message, M.MAV_SEVERITY_WARNING)
                self.svc.notify("pilot_override", mode=self.svc.mode_name(self.svc.vehicle.mode),
                                armed=self.svc.vehicle.armed)
            else:
                self.svc.event(f"goal abandoned: {end.message}", M.MAV_SEVERITY_WARNING)
                self.svc.notify("failsafe", reason=end.message, goal_kept=False)
            self.svc.orders.drop()
            return
        finally:
            self.svc.stats.drive_s += self.svc.clock.now() - t_drive
            self.svc.goal_id = None
        if result is None or result is Outcome.INTERRUPTED:
            return
        if result is Outcome.REACHED:
            self.svc.stats.goals_reached += 1
        if self.svc.orders.version != self.svc.goal_version:
            return                                   # a new goal came in as this one ended: drive on
        self.svc.orders.drop()
        await self.svc.finish(result)

    async def _unless_superseded(self, aw: Awaitable[None], version: int) -> bool:
        """Await ``aw`` unless the orders change or a signal comes first (then it is cancelled):
        True when it completed."""
        work = asyncio.ensure_future(aw)
        while not work.done():
            if self.svc.stop.is_set() or self.svc.orders.version != version:
                work.cancel()
                with contextlib.suppress(asyncio.CancelledError, Exception):
                    await work
                if self.svc.stop.is_set():
                    raise RunEnded(Outcome.INTERRUPTED, "interrupted")
                return False
            await asyncio.wait({work}, timeout=self.svc.clock.wall(0.05))
        work.result()
        return True

    async def _hold(self) -> None:
        """The ``hold`` command: zero velocity and HOLD, unless a pilot has the rover by now."""
        self.svc.orders.hold_requested = False
        v = self.svc.vehicle
        v.drain()
        if v.closed:
            return
        if not self._parked(v.mode):
            log.warning("hold: mode %s, a pilot has the rover; not switching it", self.svc.mode_name(v.mode))
            return
        ap = self.svc.autopilot
        v.send_setpoint(STOP)
        # asked even when the last HEARTBEAT says HOLD: a GUIDED request may still be in flight
        # (hold during engage), and ArduPilot accepts a switch to the mode it is in
        try:
            await asyncio.wait_for(v.set_mode(ap.hold_mode), self.svc.clock.wall(3.0))
            self.svc.event(f"{ap.mode_name(ap.hold_mode)} on the operator's command")
        except (LinkError, CommandRejectedError, TimeoutError) as exc:
            log.warning("could not switch to HOLD: %s", exc)
